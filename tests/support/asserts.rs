//! Checks shared by the dense kernels' tests (`assert_err!`, `bits`).
//! Included by those tests with `#[path]` (not part of the testkit
//! library, so the macro needs no export).

use fourd_core::Error;

/// An error, or the error of a `Result` (panics on `Ok`).
pub trait IntoErr {
    /// The error.
    fn into_err(self) -> Error;
}

impl IntoErr for Error {
    fn into_err(self) -> Error {
        self
    }
}

impl<T> IntoErr for Result<T, Error> {
    fn into_err(self) -> Error {
        self.err().expect("an error")
    }
}

/// Asserts that `$e` (an `Error` or a `Result`) is `Error::$kind` naming
/// `$what`.
macro_rules! assert_err {
    ($e:expr, $kind:ident, $what:literal) => {{
        let e = $crate::asserts::IntoErr::into_err($e);
        assert!(
            matches!(e, fourd_core::Error::$kind { what: $what, .. }),
            "{e:?}"
        );
    }};
}

/// The bits of f32 values, to compare outputs bit for bit (NaN payloads
/// and signed zeros included) with `assert_eq!`.
pub fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}
