//! The model blob: one read-only byte image holding a [`Config`], a
//! [`Precision`] and every named tensor, read zero-copy.
//!
//! The byte layout is documented field by field in `docs/model-blob.md`;
//! the constants of [`layout`] are its single source of truth (the std-side
//! writer, `fourd_quant::blob::write_blob`, uses the encoders of this
//! module). In short, all integers little-endian:
//!
//! ```text
//! [0, 208)                 header: magic "FOURDMDL", version 1, endianness
//!                          marker, header size, precision, payload offset /
//!                          length, payload CRC32, metadata CRC32, tensor
//!                          count, names length, the Config (144 bytes)
//! [208, 208 + 48 n)        tensor table: n fixed-size 48-byte entries sorted
//!                          by (FNV-1a 64 hash of the name, name bytes)
//! [.., + names_len)        the names (UTF-8), each entry's `u16` length +
//!                          offset point into it
//! [payload_offset, + len)  payload (16-aligned): the tensors' data, in table
//!                          order, each at a 16-aligned offset
//! ```
//!
//! # Reading
//! [`BlobSource::parse`] checks everything once (header bounds, magic,
//! endianness, version, both checksums, the config's codes and
//! [`Config::validate`], every table entry: dtype, rank, shape vs byte
//! length, name bounds / UTF-8 / hash, data inside the payload, 16-byte
//! alignment, table order, duplicates and overlaps). Afterwards a lookup is
//! a binary search over the hash-sorted table plus a name compare, and
//! tensors are served as slices of the blob via `bytemuck::try_cast_slice`
//! (no copy). The blob must start at a 16-aligned address
//! ([`Error::Misaligned`] otherwise): put it in an [`AlignedBlob`] (see
//! [`include_blob!`](crate::include_blob)) or any 16-aligned buffer.
//!
//! ```ignore
//! static BLOB: &[u8] = fourd_core::include_blob!("model.fdm");
//! let model = Model::from_bytes(BLOB)?;          // owns the BlobSource
//! let mut engine = Engine::<I8Backend>::new(&model, arena)?;
//! ```
//!
//! [`Model::from_bytes`] keeps the [`BlobSource`] inside the [`Model`] by
//! value, so nothing else has to outlive it; `BlobSource` also implements
//! [`TensorSource`] for callers that want `Model::new(cfg, p, &source)`.
//!
//! The payload is read in place, so it must be little-endian like the host:
//! on a big-endian target every blob is rejected with
//! [`BlobProblem::WrongEndianness`].

use core::fmt;

use super::{DType, Model, Precision, TensorData, TensorName, TensorSource, TensorWant};
use crate::config::{Capacities, ClassSet, Config, ImageBackbone};
use crate::error::{Error, Result};

/// The byte layout of a version-1 blob: offsets of every header field and
/// table-entry field, and the fixed sizes.
pub mod layout {
    /// `b"FOURDMDL"` at offset 0.
    pub const MAGIC: [u8; 8] = *b"FOURDMDL";
    /// The format version this reader reads and the writer writes.
    pub const VERSION: u32 = 1;
    /// Written as a little-endian u32 (bytes `04 03 02 01`); a big-endian
    /// writer would produce `01 02 03 04`.
    pub const ENDIAN_MARKER: u32 = 0x0102_0304;
    /// Alignment of the blob start, the payload and every tensor.
    pub const ALIGN: usize = 16;
    /// Bytes of the version-1 header (also stored in it).
    pub const HEADER_BYTES: usize = 208;
    /// Bytes of the serialised config.
    pub const CONFIG_BYTES: usize = 144;
    /// Bytes of one tensor-table entry.
    pub const ENTRY_BYTES: usize = 48;
    /// Bytes of the preset-name field of the config (UTF-8, NUL padded).
    pub const CONFIG_NAME_BYTES: usize = 16;
    /// Most dimensions a stored tensor may have.
    pub const MAX_RANK: usize = 4;

    /// Header: `[u8; 8]` magic.
    pub const H_MAGIC: usize = 0;
    /// Header: u32 format version.
    pub const H_VERSION: usize = 8;
    /// Header: u32 endianness marker.
    pub const H_ENDIAN: usize = 12;
    /// Header: u32 header size in bytes (= offset of the tensor table).
    pub const H_HEADER_SIZE: usize = 16;
    /// Header: u32 precision code (0 f32, 1 int8).
    pub const H_PRECISION: usize = 20;
    /// Header: u64 payload offset from the blob start (16-aligned).
    pub const H_PAYLOAD_OFFSET: usize = 24;
    /// Header: u64 payload length in bytes.
    pub const H_PAYLOAD_LEN: usize = 32;
    /// Header: u32 CRC32 (ISO-HDLC) of the payload bytes.
    pub const H_PAYLOAD_CRC: usize = 40;
    /// Header: u32 CRC32 of bytes `[0, payload_offset)` with this field
    /// read as zero (header, config, table, names, padding).
    pub const H_META_CRC: usize = 44;
    /// Header: u32 number of tensors.
    pub const H_TENSOR_COUNT: usize = 48;
    /// Header: u32 bytes of the names region.
    pub const H_NAMES_LEN: usize = 52;
    /// Header: the config, [`CONFIG_BYTES`] bytes.
    pub const H_CONFIG: usize = 56;
    /// Header: reserved bytes up to [`HEADER_BYTES`], zero.
    pub const H_RESERVED: usize = H_CONFIG + CONFIG_BYTES;

    /// Entry: u64 FNV-1a 64 hash of the name bytes.
    pub const E_HASH: usize = 0;
    /// Entry: u64 data offset from the payload start (16-aligned).
    pub const E_OFFSET: usize = 8;
    /// Entry: u64 data length in bytes.
    pub const E_LEN: usize = 16;
    /// Entry: `[u32; 4]` shape (dimensions past the rank are 0).
    pub const E_SHAPE: usize = 24;
    /// Entry: u32 name offset from the names-region start.
    pub const E_NAME_OFFSET: usize = 40;
    /// Entry: u16 name length in bytes.
    pub const E_NAME_LEN: usize = 44;
    /// Entry: u8 dtype code (0 f32, 1 i8, 2 i32).
    pub const E_DTYPE: usize = 46;
    /// Entry: u8 rank (0 to [`MAX_RANK`]; rank 0 is a single element).
    pub const E_RANK: usize = 47;
}

use layout::*;

pub use crate::error::BlobProblem;

fn blob_err(problem: BlobProblem, at: usize) -> Error {
    Error::Blob {
        problem,
        at,
        tensor: None,
    }
}

fn tensor_err(problem: BlobProblem, at: usize, name: &str) -> Error {
    Error::Blob {
        problem,
        at,
        tensor: Some(TensorName::new(name)),
    }
}

// ---------------------------------------------------------------- hashes --

/// The 256-entry table of the reflected CRC-32 polynomial 0xEDB88320,
/// generated at compile time.
const CRC_TABLE: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

/// Streaming CRC-32/ISO-HDLC (the IEEE 802.3 / zlib / PNG CRC: reflected
/// polynomial 0x04C11DB7, init and final xor 0xFFFFFFFF; `crc` crate's
/// `CRC_32_ISO_HDLC`, check value `crc32(b"123456789") == 0xCBF43926`).
#[derive(Clone, Copy, Debug)]
pub struct Crc32 {
    state: u32,
}

impl Default for Crc32 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc32 {
    /// A fresh CRC.
    pub const fn new() -> Self {
        Crc32 { state: !0 }
    }

    /// Feeds `bytes`.
    pub fn update(&mut self, bytes: &[u8]) {
        let mut c = self.state;
        for &b in bytes {
            // Index < 256 by the mask.
            c = CRC_TABLE[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
        }
        self.state = c;
    }

    /// The CRC of everything fed.
    pub const fn finish(&self) -> u32 {
        !self.state
    }
}

/// CRC-32/ISO-HDLC of `bytes` (see [`Crc32`]).
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = Crc32::new();
    c.update(bytes);
    c.finish()
}

/// FNV-1a 64 of `bytes` (offset basis 0xcbf29ce484222325, prime
/// 0x100000001b3): the tensor-table key of a name.
pub const fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut i = 0;
    while i < bytes.len() {
        h ^= bytes[i] as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
        i += 1;
    }
    h
}

// ------------------------------------------------------- field access --

fn get<const N: usize>(bytes: &[u8], at: usize) -> Option<[u8; N]> {
    let end = at.checked_add(N)?;
    bytes.get(at..end)?.try_into().ok()
}

fn rd_u8(bytes: &[u8], at: usize) -> Option<u8> {
    bytes.get(at).copied()
}

fn rd_u16(bytes: &[u8], at: usize) -> Option<u16> {
    get::<2>(bytes, at).map(u16::from_le_bytes)
}

fn rd_u32(bytes: &[u8], at: usize) -> Option<u32> {
    get::<4>(bytes, at).map(u32::from_le_bytes)
}

fn rd_u64(bytes: &[u8], at: usize) -> Option<u64> {
    get::<8>(bytes, at).map(u64::from_le_bytes)
}

/// `BlobProblem::Truncated`: `needed` bytes, `got` present, found at `at`.
fn truncated(needed: usize, got: usize, at: usize) -> Error {
    blob_err(BlobProblem::Truncated { needed, got }, at)
}

/// A u32 field of the (already length-checked) header.
fn hdr_u32(bytes: &[u8], at: usize) -> Result<u32> {
    rd_u32(bytes, at).ok_or(truncated(at + 4, bytes.len(), at))
}

/// A u64 header field as `usize` (`BadHeader` when it does not fit).
fn hdr_usize64(bytes: &[u8], at: usize) -> Result<usize> {
    let v = rd_u64(bytes, at).ok_or(truncated(at + 8, bytes.len(), at))?;
    usize::try_from(v).map_err(|_| blob_err(BlobProblem::BadHeader, at))
}

fn put(out: &mut [u8], at: usize, src: &[u8]) -> Result<()> {
    let got = out.len();
    let dst = at
        .checked_add(src.len())
        .and_then(|end| out.get_mut(at..end))
        .ok_or(Error::ShapeMismatch {
            what: "model blob buffer",
            expected: at.saturating_add(src.len()),
            got,
        })?;
    dst.copy_from_slice(src);
    Ok(())
}

fn to_u32(what: &'static str, v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::OutOfRange {
        what,
        index: 0,
        value: v as i64,
        min: 0,
        max: u32::MAX as i64,
    })
}

// ------------------------------------------------------------- codes --

/// The precision code stored at [`layout::H_PRECISION`].
pub const fn precision_code(p: Precision) -> u32 {
    match p {
        Precision::F32 => 0,
        Precision::Int8 => 1,
    }
}

fn precision_of(code: u32) -> Option<Precision> {
    match code {
        0 => Some(Precision::F32),
        1 => Some(Precision::Int8),
        _ => None,
    }
}

/// The dtype code stored at [`layout::E_DTYPE`].
pub const fn dtype_code(d: DType) -> u8 {
    match d {
        DType::F32 => 0,
        DType::I8 => 1,
        DType::I32 => 2,
    }
}

fn dtype_of(code: u8) -> Option<DType> {
    match code {
        0 => Some(DType::F32),
        1 => Some(DType::I8),
        2 => Some(DType::I32),
        _ => None,
    }
}

/// Bytes per element of `d`.
pub const fn dtype_size(d: DType) -> usize {
    match d {
        DType::F32 | DType::I32 => 4,
        DType::I8 => 1,
    }
}

const fn backbone_code(b: ImageBackbone) -> u32 {
    match b {
        ImageBackbone::ResNet18 => 0,
        ImageBackbone::ResNet50 => 1,
    }
}

const fn classes_code(c: ClassSet) -> u32 {
    match c {
        ClassSet::NuScenes => 0,
        ClassSet::SemanticKitti => 1,
    }
}

// ------------------------------------------------------------ config --

/// The config's u32 / f32 fields after the 16-byte name, in stored order
/// (offsets relative to the config start: name at 0, then 4 bytes each
/// from 16). `docs/model-blob.md` lists them with their offsets.
fn config_words(c: &Config) -> Result<[u32; 32]> {
    let u = |what, v| to_u32(what, v);
    let k = &c.capacities;
    let w = &c.widths;
    Ok([
        u("config.d_model", c.d_model)?,
        u("config.widths", w[0])?,
        u("config.widths", w[1])?,
        u("config.widths", w[2])?,
        u("config.widths", w[3])?,
        u("config.widths", w[4])?,
        u("config.widths", w[5])?,
        u("config.widths", w[6])?,
        u("config.widths", w[7])?,
        u("config.widths", w[8])?,
        u("config.queries", c.queries)?,
        u("config.heads", c.heads)?,
        u("config.ffn", c.ffn)?,
        backbone_code(c.backbone),
        u("config.image_width", c.image_width)?,
        classes_code(c.classes),
        u("config.t_hist", c.t_hist)?,
        c.voxel_size.to_bits(),
        c.max_range.to_bits(),
        c.score_threshold.to_bits(),
        c.tam_threshold.to_bits(),
        u("config.max_points", k.max_points)?,
        u("config.max_voxels", k.max_voxels[0])?,
        u("config.max_voxels", k.max_voxels[1])?,
        u("config.max_voxels", k.max_voxels[2])?,
        u("config.max_voxels", k.max_voxels[3])?,
        u("config.max_voxels", k.max_voxels[4])?,
        u("config.max_cameras", k.max_cameras)?,
        u("config.max_image", k.max_image.0)?,
        u("config.max_image", k.max_image.1)?,
        u("config.max_projections", k.max_projections)?,
        u("config.max_tracks", k.max_tracks)?,
    ])
}

/// `cfg` serialised as the blob stores it ([`layout::CONFIG_BYTES`]):
/// the preset name (UTF-8, NUL padded, at most 16 bytes, else
/// `InvalidParameter("config.name")`), then 32 little-endian u32 words.
/// Sizes above `u32::MAX` are `OutOfRange` naming the field.
pub fn encode_config(cfg: &Config) -> Result<[u8; CONFIG_BYTES]> {
    let mut out = [0u8; CONFIG_BYTES];
    let name = cfg.name.as_bytes();
    if name.len() > CONFIG_NAME_BYTES || name.contains(&0) {
        return Err(Error::InvalidParameter {
            what: "config.name",
            reason: "must be at most 16 bytes of UTF-8 without NUL",
        });
    }
    put(&mut out, 0, name)?;
    for (i, w) in config_words(cfg)?.iter().enumerate() {
        put(&mut out, CONFIG_NAME_BYTES + 4 * i, &w.to_le_bytes())?;
    }
    Ok(out)
}

/// The stored preset name of a config field region (`None`: not UTF-8).
fn stored_name(cfg: &[u8]) -> Option<&str> {
    let raw = cfg.get(..CONFIG_NAME_BYTES)?;
    let len = raw.iter().position(|&b| b == 0).unwrap_or(raw.len());
    // Bytes after the first NUL must be NUL too (one canonical form).
    if raw.get(len..)?.iter().any(|&b| b != 0) {
        return None;
    }
    core::str::from_utf8(raw.get(..len)?).ok()
}

/// Reads a config stored by [`encode_config`] (`at`: its offset in the
/// blob, for errors) and validates it. `Config::name` is `&'static str`,
/// so a stored preset name (`paper`, `embedded`, `tiny`) maps to the
/// preset's name and any other to `"custom"`; [`BlobSource::config_name`]
/// gives the stored one.
pub fn decode_config(cfg: &[u8], at: usize) -> Result<Config> {
    if cfg.len() < CONFIG_BYTES {
        return Err(truncated(at + CONFIG_BYTES, at + cfg.len(), at));
    }
    let name = stored_name(cfg).ok_or(blob_err(BlobProblem::BadConfig, at))?;
    let name = match Config::preset(name) {
        Some(p) => p.name,
        None => "custom",
    };
    let word = |i: usize| -> Result<u32> {
        let off = CONFIG_NAME_BYTES + 4 * i;
        rd_u32(cfg, off).ok_or(blob_err(BlobProblem::BadConfig, at + off))
    };
    let size = |i: usize| -> Result<usize> {
        usize::try_from(word(i)?)
            .map_err(|_| blob_err(BlobProblem::BadConfig, at + CONFIG_NAME_BYTES + 4 * i))
    };
    let f = |i: usize| -> Result<f32> { word(i).map(f32::from_bits) };
    let code_err = |i: usize| blob_err(BlobProblem::BadConfig, at + CONFIG_NAME_BYTES + 4 * i);
    let backbone = match word(13)? {
        0 => ImageBackbone::ResNet18,
        1 => ImageBackbone::ResNet50,
        _ => return Err(code_err(13)),
    };
    let classes = match word(15)? {
        0 => ClassSet::NuScenes,
        1 => ClassSet::SemanticKitti,
        _ => return Err(code_err(15)),
    };
    let c = Config {
        name,
        d_model: size(0)?,
        widths: [
            size(1)?,
            size(2)?,
            size(3)?,
            size(4)?,
            size(5)?,
            size(6)?,
            size(7)?,
            size(8)?,
            size(9)?,
        ],
        queries: size(10)?,
        heads: size(11)?,
        ffn: size(12)?,
        backbone,
        image_width: size(14)?,
        classes,
        t_hist: size(16)?,
        voxel_size: f(17)?,
        max_range: f(18)?,
        score_threshold: f(19)?,
        tam_threshold: f(20)?,
        capacities: Capacities {
            max_points: size(21)?,
            max_voxels: [size(22)?, size(23)?, size(24)?, size(25)?, size(26)?],
            max_cameras: size(27)?,
            max_image: (size(28)?, size(29)?),
            max_projections: size(30)?,
            max_tracks: size(31)?,
        },
    };
    c.validate()?;
    Ok(c)
}

// ------------------------------------------------------------ header --

/// The variable fields of a version-1 header (the writer's input to
/// [`encode_header`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlobHeader {
    /// The model's precision.
    pub precision: Precision,
    /// Number of table entries.
    pub tensor_count: usize,
    /// Bytes of the names region.
    pub names_len: usize,
    /// Payload offset (16-aligned, at or after the names region).
    pub payload_offset: usize,
    /// Payload bytes.
    pub payload_len: usize,
}

impl BlobHeader {
    /// Offset of the names region: the header plus the table.
    pub fn names_offset(&self) -> Option<usize> {
        self.tensor_count
            .checked_mul(ENTRY_BYTES)?
            .checked_add(HEADER_BYTES)
    }
}

/// The [`layout::HEADER_BYTES`] header for `h` and `cfg`, both CRC fields
/// zero (fill them with [`seal`] once table, names and payload are in
/// place).
pub fn encode_header(h: &BlobHeader, cfg: &Config) -> Result<[u8; HEADER_BYTES]> {
    let mut out = [0u8; HEADER_BYTES];
    put(&mut out, H_MAGIC, &MAGIC)?;
    put(&mut out, H_VERSION, &VERSION.to_le_bytes())?;
    put(&mut out, H_ENDIAN, &ENDIAN_MARKER.to_le_bytes())?;
    put(
        &mut out,
        H_HEADER_SIZE,
        &(HEADER_BYTES as u32).to_le_bytes(),
    )?;
    put(
        &mut out,
        H_PRECISION,
        &precision_code(h.precision).to_le_bytes(),
    )?;
    put(
        &mut out,
        H_PAYLOAD_OFFSET,
        &(h.payload_offset as u64).to_le_bytes(),
    )?;
    put(
        &mut out,
        H_PAYLOAD_LEN,
        &(h.payload_len as u64).to_le_bytes(),
    )?;
    let count = to_u32("model blob tensor count", h.tensor_count)?;
    put(&mut out, H_TENSOR_COUNT, &count.to_le_bytes())?;
    let names = to_u32("model blob names length", h.names_len)?;
    put(&mut out, H_NAMES_LEN, &names.to_le_bytes())?;
    put(&mut out, H_CONFIG, &encode_config(cfg)?)?;
    Ok(out)
}

/// One table entry (the writer's input to [`encode_entry`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EntryFields<'a> {
    /// The name (its FNV-1a 64 hash is stored).
    pub name: &'a str,
    /// Offset of the name in the names region.
    pub name_offset: usize,
    /// Element type.
    pub dtype: DType,
    /// Shape, at most [`layout::MAX_RANK`] dimensions.
    pub shape: &'a [usize],
    /// Data offset from the payload start.
    pub offset: usize,
    /// Data bytes.
    pub len: usize,
}

/// The [`layout::ENTRY_BYTES`] bytes of one table entry. Errors: rank
/// above 4, a dimension above `u32::MAX` or a name longer than `u16::MAX`
/// bytes (`OutOfRange`).
pub fn encode_entry(e: &EntryFields<'_>) -> Result<[u8; ENTRY_BYTES]> {
    let mut out = [0u8; ENTRY_BYTES];
    if e.shape.len() > MAX_RANK {
        return Err(Error::OutOfRange {
            what: "model blob tensor rank",
            index: 0,
            value: e.shape.len() as i64,
            min: 0,
            max: MAX_RANK as i64,
        });
    }
    let name_len = u16::try_from(e.name.len()).map_err(|_| Error::OutOfRange {
        what: "model blob tensor name length",
        index: 0,
        value: e.name.len() as i64,
        min: 1,
        max: u16::MAX as i64,
    })?;
    put(&mut out, E_HASH, &fnv1a64(e.name.as_bytes()).to_le_bytes())?;
    put(&mut out, E_OFFSET, &(e.offset as u64).to_le_bytes())?;
    put(&mut out, E_LEN, &(e.len as u64).to_le_bytes())?;
    for (i, &d) in e.shape.iter().enumerate() {
        put(
            &mut out,
            E_SHAPE + 4 * i,
            &to_u32("model blob tensor shape", d)?.to_le_bytes(),
        )?;
    }
    let name_off = to_u32("model blob name offset", e.name_offset)?;
    put(&mut out, E_NAME_OFFSET, &name_off.to_le_bytes())?;
    put(&mut out, E_NAME_LEN, &name_len.to_le_bytes())?;
    put(&mut out, E_DTYPE, &[dtype_code(e.dtype)])?;
    put(&mut out, E_RANK, &[e.shape.len() as u8])?;
    Ok(out)
}

/// CRC32 of the payload `[payload, payload + payload_len)` of `bytes`.
fn payload_crc(bytes: &[u8], payload: usize, payload_len: usize) -> Option<u32> {
    Some(crc32(
        bytes.get(payload..payload.checked_add(payload_len)?)?,
    ))
}

/// CRC32 of `bytes[..payload]` with the metadata-CRC field read as zero
/// (so it covers the stored payload CRC too).
fn meta_crc(bytes: &[u8], payload: usize) -> Option<u32> {
    let mut meta = Crc32::new();
    meta.update(bytes.get(..H_META_CRC)?);
    meta.update(&[0; 4]);
    meta.update(bytes.get(H_META_CRC + 4..payload)?);
    Some(meta.finish())
}

/// Writes both CRC fields of the blob in `bytes` from its current content
/// (the writer's last step; also re-seals a deliberately edited blob).
/// Errors: `Error::Blob` `Truncated` / `BadHeader` when the header's
/// regions do not fit `bytes`.
pub fn seal(bytes: &mut [u8]) -> Result<()> {
    if bytes.len() < HEADER_BYTES {
        return Err(truncated(HEADER_BYTES, bytes.len(), 0));
    }
    let payload = hdr_usize64(bytes, H_PAYLOAD_OFFSET)?;
    let payload_len = hdr_usize64(bytes, H_PAYLOAD_LEN)?;
    if payload < HEADER_BYTES {
        return Err(blob_err(BlobProblem::BadHeader, H_PAYLOAD_OFFSET));
    }
    let needed = payload
        .checked_add(payload_len)
        .ok_or(blob_err(BlobProblem::BadHeader, H_PAYLOAD_LEN))?;
    let short = truncated(needed, bytes.len(), H_PAYLOAD_LEN);
    let p = payload_crc(bytes, payload, payload_len).ok_or(short)?;
    put(bytes, H_PAYLOAD_CRC, &p.to_le_bytes())?;
    let m = meta_crc(bytes, payload).ok_or(short)?;
    put(bytes, H_META_CRC, &m.to_le_bytes())?;
    Ok(())
}

// ------------------------------------------------------------ reader --

/// One stored tensor, borrowed from the blob.
#[derive(Clone, Copy, Debug)]
pub struct BlobTensor<'m> {
    /// Its name.
    pub name: &'m str,
    /// Its data (zero-copy).
    pub data: TensorData<'m>,
    dims: [u32; MAX_RANK],
    rank: u8,
}

impl BlobTensor<'_> {
    /// The stored shape (`rank` dimensions).
    pub fn shape(&self) -> &[u32] {
        self.dims.get(..self.rank as usize).unwrap_or(&[])
    }

    /// Whether the stored shape is `shape`.
    pub fn has_shape(&self, shape: &[usize]) -> bool {
        let s = self.shape();
        s.len() == shape.len() && s.iter().zip(shape).all(|(&a, &b)| a as usize == b)
    }
}

/// A checked model blob serving its tensors zero-copy (see the module
/// docs). `Copy`: it is a slice and a few offsets.
#[derive(Clone, Copy)]
pub struct BlobSource<'m> {
    bytes: &'m [u8],
    config: Config,
    precision: Precision,
    count: usize,
    names: usize,
    names_len: usize,
    payload: usize,
    payload_len: usize,
}

impl fmt::Debug for BlobSource<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BlobSource")
            .field("bytes", &self.bytes.len())
            .field("config", &self.config.name)
            .field("precision", &self.precision)
            .field("tensors", &self.count)
            .finish()
    }
}

/// Where the regions of a blob are (from its header).
struct Regions {
    count: usize,
    names: usize,
    names_len: usize,
    payload: usize,
    payload_len: usize,
}

impl<'m> BlobSource<'m> {
    /// Checks the whole blob `bytes` (see the module docs for the order)
    /// and returns the reader. `bytes` must start at a 16-aligned address
    /// (`Error::Misaligned { what: "model blob", .. }`); bytes after the
    /// payload are ignored (a flash partition may be larger than the
    /// blob). Every format problem is an [`Error::Blob`] with the byte
    /// offset of the offending field (of the table entry for tensor
    /// problems, with the tensor's name when it could be read); an
    /// invalid config is [`Config::validate`]'s error.
    pub fn parse(bytes: &'m [u8]) -> Result<Self> {
        let r = Self::check_header(bytes)?;
        let config = decode_config(bytes.get(H_CONFIG..).unwrap_or(&[]), H_CONFIG)?;
        let precision = rd_u32(bytes, H_PRECISION)
            .and_then(precision_of)
            .ok_or(blob_err(BlobProblem::BadHeader, H_PRECISION))?;
        let blob = BlobSource {
            bytes,
            config,
            precision,
            count: r.count,
            names: r.names,
            names_len: r.names_len,
            payload: r.payload,
            payload_len: r.payload_len,
        };
        blob.check_table()?;
        Ok(blob)
    }

    /// Identification, region bounds and both checksums.
    fn check_header(bytes: &[u8]) -> Result<Regions> {
        let len = bytes.len();
        let n = len.min(MAGIC.len());
        if bytes.get(..n) != MAGIC.get(..n) {
            return Err(blob_err(BlobProblem::BadMagic, H_MAGIC));
        }
        if let Some(marker) = rd_u32(bytes, H_ENDIAN) {
            if marker == ENDIAN_MARKER.swap_bytes() || cfg!(target_endian = "big") {
                return Err(blob_err(BlobProblem::WrongEndianness, H_ENDIAN));
            }
            if marker != ENDIAN_MARKER {
                return Err(blob_err(BlobProblem::BadHeader, H_ENDIAN));
            }
        }
        if let Some(v) = rd_u32(bytes, H_VERSION) {
            if v != VERSION {
                return Err(blob_err(
                    BlobProblem::UnsupportedVersion { got: v },
                    H_VERSION,
                ));
            }
        }
        if len < HEADER_BYTES {
            return Err(truncated(HEADER_BYTES, len, len));
        }
        let addr = bytes.as_ptr() as usize;
        if addr % ALIGN != 0 {
            return Err(Error::Misaligned {
                what: "model blob",
                align: ALIGN,
                addr,
            });
        }
        if hdr_u32(bytes, H_HEADER_SIZE)? != HEADER_BYTES as u32 {
            return Err(blob_err(BlobProblem::BadHeader, H_HEADER_SIZE));
        }
        if let Some(i) = bytes
            .get(H_RESERVED..HEADER_BYTES)
            .and_then(|r| r.iter().position(|&b| b != 0))
        {
            return Err(blob_err(BlobProblem::BadHeader, H_RESERVED + i));
        }
        let count = hdr_u32(bytes, H_TENSOR_COUNT)? as usize;
        let names_len = hdr_u32(bytes, H_NAMES_LEN)? as usize;
        let payload = hdr_usize64(bytes, H_PAYLOAD_OFFSET)?;
        let payload_len = hdr_usize64(bytes, H_PAYLOAD_LEN)?;
        let bad = |at| blob_err(BlobProblem::BadHeader, at);
        let names = count
            .checked_mul(ENTRY_BYTES)
            .and_then(|t| t.checked_add(HEADER_BYTES))
            .ok_or(bad(H_TENSOR_COUNT))?;
        let names_end = names.checked_add(names_len).ok_or(bad(H_NAMES_LEN))?;
        if payload < names_end || payload % ALIGN != 0 {
            // Checked before the lengths so that a huge count or names
            // length is a header error, not a "truncated" one.
            if names_end > len {
                return Err(truncated(names_end, len, H_TENSOR_COUNT));
            }
            return Err(bad(H_PAYLOAD_OFFSET));
        }
        let end = payload.checked_add(payload_len).ok_or(bad(H_PAYLOAD_LEN))?;
        if end > len {
            return Err(truncated(end, len, H_PAYLOAD_LEN));
        }
        let m_crc = meta_crc(bytes, payload).ok_or(bad(H_PAYLOAD_OFFSET))?;
        let p_crc = payload_crc(bytes, payload, payload_len).ok_or(bad(H_PAYLOAD_LEN))?;
        // The header field at `at` must hold `got`; `problem` names a mismatch.
        let check_crc = |at, got, problem: fn(u32, u32) -> BlobProblem| {
            let stored = hdr_u32(bytes, at)?;
            if stored == got {
                Ok(())
            } else {
                Err(blob_err(problem(stored, got), at))
            }
        };
        check_crc(H_META_CRC, m_crc, |expected, got| {
            BlobProblem::MetaChecksumMismatch { expected, got }
        })?;
        check_crc(H_PAYLOAD_CRC, p_crc, |expected, got| {
            BlobProblem::ChecksumMismatch { expected, got }
        })?;
        Ok(Regions {
            count,
            names,
            names_len,
            payload,
            payload_len,
        })
    }

    /// Every entry, in order: well formed, sorted, unique, non-overlapping.
    fn check_table(&self) -> Result<()> {
        let mut prev: Option<(u64, &str)> = None;
        let mut prev_end = 0usize;
        for i in 0..self.count {
            let at = HEADER_BYTES + i * ENTRY_BYTES;
            let (hash, t, offset) = self.entry(i)?;
            let bytes = t.data.len() * dtype_size(t.data.dtype());
            if let Some((ph, pn)) = prev {
                match (ph, pn.as_bytes()).cmp(&(hash, t.name.as_bytes())) {
                    core::cmp::Ordering::Less => {}
                    core::cmp::Ordering::Equal => {
                        return Err(tensor_err(BlobProblem::DuplicateTensor, at, t.name))
                    }
                    core::cmp::Ordering::Greater => {
                        return Err(tensor_err(BlobProblem::UnsortedTable, at, t.name))
                    }
                }
            }
            if offset < prev_end {
                return Err(tensor_err(BlobProblem::TensorOverlap, at, t.name));
            }
            prev = Some((hash, t.name));
            prev_end = offset + bytes;
        }
        Ok(())
    }

    /// Entry `i` checked on its own: `(hash, tensor, payload offset)`.
    fn entry(&self, i: usize) -> Result<(u64, BlobTensor<'m>, usize)> {
        let b = self.bytes;
        let at = i
            .checked_mul(ENTRY_BYTES)
            .and_then(|o| o.checked_add(HEADER_BYTES))
            .ok_or(blob_err(BlobProblem::BadHeader, H_TENSOR_COUNT))?;
        let bad = |p| blob_err(p, at);
        let e: [u8; ENTRY_BYTES] = get(b, at).ok_or(bad(BlobProblem::BadHeader))?;
        // In-bounds reads of the fixed-size entry.
        let field64 = |o: usize| rd_u64(&e, o).unwrap_or(0);
        let hash = field64(E_HASH);
        let name_off = rd_u32(&e, E_NAME_OFFSET).unwrap_or(0) as usize;
        let name_len = rd_u16(&e, E_NAME_LEN).unwrap_or(0) as usize;
        let name = name_off
            .checked_add(name_len)
            .filter(|&end| end <= self.names_len && name_len > 0)
            .and_then(|end| b.get(self.names + name_off..self.names + end))
            .and_then(|n| core::str::from_utf8(n).ok())
            .filter(|n| fnv1a64(n.as_bytes()) == hash)
            .ok_or(bad(BlobProblem::BadName))?;
        let terr = |p| tensor_err(p, at, name);
        let dtype = rd_u8(&e, E_DTYPE)
            .and_then(dtype_of)
            .ok_or(terr(BlobProblem::BadTensorEntry))?;
        let rank = rd_u8(&e, E_RANK).unwrap_or(u8::MAX);
        if rank as usize > MAX_RANK {
            return Err(terr(BlobProblem::BadTensorEntry));
        }
        let mut dims = [0u32; MAX_RANK];
        let mut count = 1usize;
        for (k, d) in dims.iter_mut().enumerate() {
            *d = rd_u32(&e, E_SHAPE + 4 * k).unwrap_or(u32::MAX);
            if k < rank as usize {
                count = usize::try_from(*d)
                    .ok()
                    .and_then(|d| count.checked_mul(d))
                    .ok_or(terr(BlobProblem::BadTensorEntry))?;
            } else if *d != 0 {
                return Err(terr(BlobProblem::BadTensorEntry));
            }
        }
        let expected = count
            .checked_mul(dtype_size(dtype))
            .ok_or(terr(BlobProblem::BadTensorEntry))?;
        let len = usize::try_from(field64(E_LEN)).unwrap_or(usize::MAX);
        if len != expected {
            return Err(terr(BlobProblem::TensorLenMismatch { expected, got: len }));
        }
        let offset = usize::try_from(field64(E_OFFSET)).unwrap_or(usize::MAX);
        let end = offset
            .checked_add(len)
            .filter(|&end| end <= self.payload_len)
            .ok_or(terr(BlobProblem::TensorOutOfBounds))?;
        let raw = b
            .get(self.payload + offset..self.payload + end)
            .ok_or(terr(BlobProblem::TensorOutOfBounds))?;
        if offset % ALIGN != 0 || (raw.as_ptr() as usize) % ALIGN != 0 {
            return Err(terr(BlobProblem::TensorMisaligned));
        }
        let data = match dtype {
            DType::F32 => bytemuck::try_cast_slice(raw).map(TensorData::F32),
            DType::I8 => bytemuck::try_cast_slice(raw).map(TensorData::I8),
            DType::I32 => bytemuck::try_cast_slice(raw).map(TensorData::I32),
        }
        .map_err(|_| terr(BlobProblem::TensorMisaligned))?;
        Ok((
            hash,
            BlobTensor {
                name,
                data,
                dims,
                rank,
            },
            offset,
        ))
    }

    /// The stored config.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The stored precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The preset name as stored (`Config::name` maps non-preset names to
    /// `"custom"`).
    pub fn config_name(&self) -> &'m str {
        self.bytes
            .get(H_CONFIG..)
            .and_then(stored_name)
            .unwrap_or("")
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether it holds no tensors.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The whole blob (header to payload end).
    pub fn bytes(&self) -> &'m [u8] {
        self.bytes
            .get(..self.payload + self.payload_len)
            .unwrap_or(self.bytes)
    }

    /// Tensor `i` in table order (hash order), `None` past the end.
    pub fn tensor_at(&self, i: usize) -> Option<BlobTensor<'m>> {
        if i >= self.count {
            return None;
        }
        self.entry(i).ok().map(|(_, t, _)| t)
    }

    /// Every tensor in table order.
    pub fn iter(&self) -> impl Iterator<Item = BlobTensor<'m>> + '_ {
        (0..self.count).filter_map(|i| self.tensor_at(i))
    }

    fn hash_at(&self, i: usize) -> u64 {
        rd_u64(self.bytes, HEADER_BYTES + i * ENTRY_BYTES + E_HASH).unwrap_or(u64::MAX)
    }

    /// The tensor `name`: a binary search for the first entry of its hash,
    /// then a name compare over the (rare) entries sharing it.
    pub fn find(&self, name: &str) -> Option<BlobTensor<'m>> {
        let h = fnv1a64(name.as_bytes());
        let (mut lo, mut hi) = (0usize, self.count);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if self.hash_at(mid) < h {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        (lo..self.count)
            .take_while(|&i| self.hash_at(i) == h)
            .filter_map(|i| self.tensor_at(i))
            .find(|t| t.name == name)
    }

    /// A [`Model`] holding this blob (by value) with its config and
    /// precision.
    pub fn model(self) -> Result<Model<'m>> {
        Model::from_blob(self)
    }
}

impl TensorSource for BlobSource<'_> {
    fn tensor(&self, want: &TensorWant<'_>) -> Option<TensorData<'_>> {
        self.find(want.name).map(|t| t.data)
    }
}

/// A blob in a 16-aligned wrapper, for `static`s (see [`include_blob!`](crate::include_blob)).
#[repr(C, align(16))]
pub struct AlignedBlob<const N: usize>(pub [u8; N]);

impl<const N: usize> AlignedBlob<N> {
    /// The bytes (16-aligned).
    pub const fn as_bytes(&self) -> &[u8] {
        &self.0
    }
}

/// `include_bytes!` of a model blob into a 16-aligned `static`, as a
/// `&'static [u8]` ready for [`Model::from_bytes`] (the path is relative
/// to the file invoking the macro, as for `include_bytes!`).
///
/// ```ignore
/// let model = fourd_core::model::Model::from_bytes(fourd_core::include_blob!("model.fdm"))?;
/// ```
#[macro_export]
macro_rules! include_blob {
    ($path:expr) => {{
        static BLOB: $crate::model::AlignedBlob<{ include_bytes!($path).len() }> =
            $crate::model::AlignedBlob(*include_bytes!($path));
        BLOB.as_bytes()
    }};
}
