//! Calibration ranges: the [`MinMax`] observer accumulates the per-tensor
//! minimum and maximum of every named layer output over any number of runs
//! (the calibration set) and turns them into asymmetric int8 parameters.

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};

use fourd_core::fixedpoint::QuantParams;
use fourd_core::graph::backend::{Observer, TensorView};

/// The min / max of one tensor over everything observed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    /// Smallest finite value (`+inf` while none was seen).
    pub min: f32,
    /// Largest finite value (`-inf` while none was seen).
    pub max: f32,
    /// Finite values seen.
    pub count: u64,
    /// NaN / infinite values seen (skipped: they do not widen the range).
    pub non_finite: u64,
}

impl Range {
    const EMPTY: Range = Range {
        min: f32::INFINITY,
        max: f32::NEG_INFINITY,
        count: 0,
        non_finite: 0,
    };

    fn add(&mut self, x: f32) {
        if x.is_finite() {
            self.min = self.min.min(x);
            self.max = self.max.max(x);
            self.count += 1;
        } else {
            self.non_finite += 1;
        }
    }

    fn merge(&mut self, o: &Range) {
        self.min = self.min.min(o.min);
        self.max = self.max.max(o.max);
        self.count += o.count;
        self.non_finite += o.non_finite;
    }

    /// Whether [`QuantParams::from_range`] falls back for this range: no
    /// finite value seen, or every value exactly 0 (the range widened to
    /// include 0 is empty).
    pub fn is_degenerate(&self) -> bool {
        self.count == 0 || (self.min.min(0.0) == 0.0 && self.max.max(0.0) == 0.0)
    }

    /// `QuantParams::from_range(min, max)`.
    pub fn params(&self) -> QuantParams {
        QuantParams::from_range(self.min, self.max)
    }
}

/// Something worth a look in a calibration.
#[derive(Clone, Debug, PartialEq)]
pub enum RangeWarning {
    /// Observed, but degenerate ([`Range::is_degenerate`]): the parameters
    /// are `from_range`'s fallback, scale 1/128 around zero point 0.
    Degenerate {
        /// The tensor.
        name: String,
        /// Its range.
        range: Range,
    },
    /// [`MinMax::params`] was asked for a tensor never observed and handed
    /// out the same fallback.
    NeverSeen {
        /// The tensor.
        name: String,
    },
    /// NaN / infinite values were observed (and skipped).
    NonFinite {
        /// The tensor.
        name: String,
        /// How many.
        count: u64,
    },
}

impl RangeWarning {
    /// The tensor it is about.
    pub fn name(&self) -> &str {
        match self {
            RangeWarning::Degenerate { name, .. }
            | RangeWarning::NeverSeen { name }
            | RangeWarning::NonFinite { name, .. } => name,
        }
    }
}

/// Per-tensor min/max ranges, accumulated over every observed run.
///
/// As an [`Observer`] it takes f32 views and int8 views (dequantised); graph
/// inputs that are not layer outputs are added with [`MinMax::add`].
/// Parameters are asymmetric and always cover 0
/// ([`QuantParams::from_range`]); NaN / infinite values are skipped and
/// reported by [`MinMax::warnings`].
#[derive(Debug, Default)]
pub struct MinMax {
    ranges: BTreeMap<String, Range>,
    never_seen: RefCell<BTreeSet<String>>,
}

impl Clone for MinMax {
    fn clone(&self) -> Self {
        MinMax {
            ranges: self.ranges.clone(),
            never_seen: RefCell::new(self.never_seen.borrow().clone()),
        }
    }
}

impl MinMax {
    /// No ranges.
    pub fn new() -> Self {
        Self::default()
    }

    fn entry(&mut self, name: &str) -> &mut Range {
        self.ranges.entry(name.to_string()).or_insert(Range::EMPTY)
    }

    /// Widens the range of `name` by `values` (graph inputs, ...). An empty
    /// slice still registers `name` (as a degenerate range).
    pub fn add(&mut self, name: &str, values: &[f32]) {
        let r = self.entry(name);
        values.iter().for_each(|&x| r.add(x));
    }

    /// [`MinMax::add`] for any iterator of values.
    pub fn add_iter(&mut self, name: &str, values: impl IntoIterator<Item = f32>) {
        let r = self.entry(name);
        values.into_iter().for_each(|x| r.add(x));
    }

    /// Widens every range by `other`'s (calibration split over workers).
    pub fn merge(&mut self, other: &MinMax) {
        for (k, o) in &other.ranges {
            self.entry(k).merge(o);
        }
    }

    /// Forgets `name` (returns its range).
    pub fn remove(&mut self, name: &str) -> Option<Range> {
        self.ranges.remove(name)
    }

    /// The range of `name`, if observed.
    pub fn range(&self, name: &str) -> Option<Range> {
        self.ranges.get(name).copied()
    }

    /// Whether `name` was observed.
    pub fn contains(&self, name: &str) -> bool {
        self.ranges.contains_key(name)
    }

    /// The observed names, ascending.
    pub fn names(&self) -> impl Iterator<Item = &str> + '_ {
        self.ranges.keys().map(String::as_str)
    }

    /// Parameters of `name` if observed (degenerate ranges give the
    /// fallback of [`QuantParams::from_range`]).
    pub fn get(&self, name: &str) -> Option<QuantParams> {
        self.ranges.get(name).map(Range::params)
    }

    /// Parameters of `name`: `QuantParams::from_range(min, max)`, widened
    /// to cover 0. Degenerate and never-observed tensors get its fallback
    /// (scale 1/128, zero point 0); the never-observed ones are remembered
    /// for [`MinMax::warnings`].
    pub fn params(&self, name: &str) -> QuantParams {
        match self.get(name) {
            Some(p) => p,
            None => {
                self.never_seen.borrow_mut().insert(name.to_string());
                QuantParams::from_range(0.0, 0.0)
            }
        }
    }

    /// Parameters of every observed tensor, by name.
    pub fn table(&self) -> BTreeMap<String, QuantParams> {
        self.ranges
            .iter()
            .map(|(k, r)| (k.clone(), r.params()))
            .collect()
    }

    /// Degenerate and non-finite observed ranges (by name) and the names
    /// [`MinMax::params`] was asked for but never observed (after them).
    pub fn warnings(&self) -> Vec<RangeWarning> {
        let mut w = Vec::new();
        for (name, r) in &self.ranges {
            if r.is_degenerate() {
                w.push(RangeWarning::Degenerate {
                    name: name.clone(),
                    range: *r,
                });
            }
            if r.non_finite > 0 {
                w.push(RangeWarning::NonFinite {
                    name: name.clone(),
                    count: r.non_finite,
                });
            }
        }
        for name in self.never_seen.borrow().iter() {
            if !self.ranges.contains_key(name) {
                w.push(RangeWarning::NeverSeen { name: name.clone() });
            }
        }
        w
    }
}

impl Observer for MinMax {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        let r = self.entry(name);
        match t {
            TensorView::F32 { data, .. } => data.iter().for_each(|&x| r.add(x)),
            TensorView::I8 { data, params, .. } => {
                data.iter().for_each(|&q| r.add(params.dequantize(q)))
            }
        }
    }
}
