//! One memory-mapped safetensors shard, with typed views into the mapping (no copies).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};

use memmap2::Mmap;
use safetensors::SafeTensors;

use crate::{Error, Result};

pub use safetensors::Dtype;

/// Name, dtype, shape and byte range (within the file) of one tensor of a shard.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    /// Byte range of the tensor's data within the whole file.
    pub start: usize,
    pub end: usize,
}

impl TensorInfo {
    /// Number of elements (product of the shape).
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// A safetensors file mapped into memory. The file is never read as a whole: the OS pages in
/// what is touched. Views borrow from the mapping.
///
/// Safety note: like every mmap reader, this assumes the file is not modified while mapped.
/// The dataset writer replaces shards by atomic rename, which leaves a mapped file intact.
#[derive(Debug)]
pub struct Shard {
    path: PathBuf,
    map: Mmap,
    tensors: BTreeMap<String, TensorInfo>,
    metadata: HashMap<String, String>,
}

impl Shard {
    /// Maps `path` and parses its safetensors header (`SafeTensors::deserialize` on the mapped
    /// bytes, which checks that offsets cover the file exactly).
    pub fn open(path: impl AsRef<Path>) -> Result<Shard> {
        let path = path.as_ref().to_path_buf();
        if cfg!(target_endian = "big") {
            return Err(Error::Unsupported(
                "safetensors data is little-endian; big-endian hosts are not supported".into(),
            ));
        }
        let file = File::open(&path).map_err(|e| Error::io(&path, e))?;
        // SAFETY: see the type's note; the mapping is read-only.
        let map = unsafe { Mmap::map(&file) }.map_err(|e| Error::io(&path, e))?;
        let base = map.as_ptr() as usize;
        let st = SafeTensors::deserialize(&map).map_err(|e| {
            Error::invalid(
                &path,
                "safetensors header",
                format!("not a valid safetensors file: {e}"),
            )
        })?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.iter() {
            let start = view.data().as_ptr() as usize - base;
            let end = start + view.data().len();
            tensors.insert(
                name.to_owned(),
                TensorInfo {
                    dtype: view.dtype(),
                    shape: view.shape().to_vec(),
                    start,
                    end,
                },
            );
        }
        drop(st);
        // The header's free-form `__metadata__` (already validated above; parsing it again is
        // cheap: headers are a few KB).
        let metadata = SafeTensors::read_metadata(&map)
            .ok()
            .and_then(|(_, m)| m.metadata().clone())
            .unwrap_or_default();
        Ok(Shard {
            path,
            map,
            tensors,
            metadata,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The whole mapped file.
    pub fn bytes(&self) -> &[u8] {
        &self.map
    }

    /// Tensors in the file, by name.
    pub fn tensors(&self) -> &BTreeMap<String, TensorInfo> {
        &self.tensors
    }

    /// The header's `__metadata__` string map (the snerl writer puts `format` and `episode`
    /// there); empty when absent.
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// A tensor's dtype, shape and offsets, if present.
    pub fn info(&self, name: &str) -> Option<&TensorInfo> {
        self.tensors.get(name)
    }

    /// Hints the OS that the file will be read front to back (checksums); best effort.
    pub(crate) fn advise_sequential(&self) {
        #[cfg(unix)]
        let _ = self.map.advise(memmap2::Advice::Sequential);
    }

    fn view(&self, name: &str, dtype: Dtype) -> Result<(&TensorInfo, &[u8])> {
        let info = self
            .tensors
            .get(name)
            .ok_or_else(|| Error::invalid(&self.path, name, "tensor is missing"))?;
        if info.dtype != dtype {
            return Err(Error::invalid(
                &self.path,
                name,
                format!("expected dtype {dtype:?}, found {:?}", info.dtype),
            ));
        }
        Ok((info, &self.map[info.start..info.end]))
    }

    /// Raw bytes of a tensor of any dtype.
    pub fn raw(&self, name: &str) -> Result<(&TensorInfo, &[u8])> {
        let info = self
            .tensors
            .get(name)
            .ok_or_else(|| Error::invalid(&self.path, name, "tensor is missing"))?;
        Ok((info, &self.map[info.start..info.end]))
    }

    /// A u8 tensor, flat in C order.
    pub fn u8(&self, name: &str) -> Result<&[u8]> {
        Ok(self.view(name, Dtype::U8)?.1)
    }

    /// An f32 tensor, flat in C order.
    pub fn f32(&self, name: &str) -> Result<&[f32]> {
        let (_, b) = self.view(name, Dtype::F32)?;
        self.cast(name, b)
    }

    /// An i32 tensor, flat in C order.
    pub fn i32(&self, name: &str) -> Result<&[i32]> {
        let (_, b) = self.view(name, Dtype::I32)?;
        self.cast(name, b)
    }

    /// An f16 tensor as its raw IEEE binary16 bits (convert with [`f16_to_f32`]).
    pub fn f16_bits(&self, name: &str) -> Result<&[u16]> {
        let (_, b) = self.view(name, Dtype::F16)?;
        self.cast(name, b)
    }

    fn cast<T: Pod>(&self, name: &str, b: &[u8]) -> Result<&[T]> {
        let size = std::mem::size_of::<T>();
        if (b.as_ptr() as usize) & (std::mem::align_of::<T>() - 1) != 0 {
            let offset = b.as_ptr() as usize - self.map.as_ptr() as usize;
            return Err(Error::invalid(
                &self.path,
                name,
                format!("data at byte offset {offset} is not aligned to {size} bytes (write shards with the safetensors library, which aligns them)"),
            ));
        }
        // SAFETY: T is a plain number type (every bit pattern valid), the pointer is aligned
        // (checked above) and the length is whole elements (safetensors checked the byte
        // length against dtype and shape).
        Ok(unsafe { std::slice::from_raw_parts(b.as_ptr().cast::<T>(), b.len() / size) })
    }
}

/// Number types any bit pattern of which is valid.
trait Pod: Copy {}
impl Pod for f32 {}
impl Pod for i32 {}
impl Pod for u16 {}

/// IEEE binary16 bits to f32 (exact; handles subnormals, infinities and NaN).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h & 0x8000) as u32) << 16;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match exp {
        0 if mant == 0 => sign,
        0 => {
            // Subnormal: value = mant * 2^-24.
            let v = mant as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        0x1f => sign | 0x7f80_0000 | (mant << 13),
        _ => sign | ((exp + 112) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

/// f32 to IEEE binary16 bits, rounding to nearest even (for writers and tests).
pub fn f32_to_f16(x: f32) -> u16 {
    let b = x.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32;
    let mant = b & 0x7f_ffff;
    if exp == 0xff {
        return sign | 0x7c00 | if mant != 0 { 0x200 } else { 0 };
    }
    let e = exp - 127 + 15;
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e <= 0 {
        if e < -10 {
            return sign;
        }
        let m = mant | 0x80_0000;
        let shift = (14 - e) as u32;
        let half = 1u32 << (shift - 1);
        let rest = m & ((1 << shift) - 1);
        let mut r = m >> shift;
        if rest > half || (rest == half && r & 1 == 1) {
            r += 1;
        }
        return sign | r as u16;
    }
    let mut r = ((e as u32) << 10) | (mant >> 13);
    let rest = mant & 0x1fff;
    if rest > 0x1000 || (rest == 0x1000 && r & 1 == 1) {
        r += 1;
    }
    sign | r as u16
}

/// Whether f16 bits encode an infinity or NaN.
pub fn f16_is_finite(h: u16) -> bool {
    h & 0x7c00 != 0x7c00
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_round_trip() {
        for &x in &[
            0.0f32, -0.0, 1.0, -2.5, 0.333, 65504.0, 6.1e-5, 1e-7, -3.0e-6,
        ] {
            let h = f32_to_f16(x);
            let y = f16_to_f32(h);
            assert!(
                (x - y).abs() <= x.abs() * 1e-3 + 6e-8,
                "{x} -> {h:#x} -> {y}"
            );
        }
        assert_eq!(f32_to_f16(1.0), 0x3c00);
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert!(f16_to_f32(0x7c00).is_infinite());
        assert!(f16_to_f32(0x7e00).is_nan());
        assert!(!f16_is_finite(0x7e00) && f16_is_finite(0x3c00));
        assert_eq!(f32_to_f16(1e6), 0x7c00);
        // Every finite f16 converts back to itself.
        for h in 0..0x7c00u16 {
            assert_eq!(f32_to_f16(f16_to_f32(h)), h);
            assert_eq!(f32_to_f16(f16_to_f32(h | 0x8000)), h | 0x8000);
        }
    }

    #[test]
    fn garbage_file_is_an_invalid_shard() {
        let dir = std::env::temp_dir().join(format!("snerl-shard-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.safetensors");
        std::fs::write(&p, b"not a safetensors file at all").unwrap();
        let e = Shard::open(&p).unwrap_err().to_string();
        assert!(
            e.contains("bad.safetensors") && e.contains("not a valid safetensors file"),
            "{e}"
        );
        let e = Shard::open(dir.join("absent.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("absent.safetensors"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
