//! Writing NumPy `.npy` files (format 1.0): what `infer` writes and the oracle reads.

use std::path::Path;

/// An array of `shape` with dtype `descr` (`<f4`, `|u1`, ...) from its raw bytes.
pub fn write(path: &Path, descr: &str, shape: &[usize], bytes: &[u8]) -> std::io::Result<()> {
    let dims = shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ");
    let comma = if shape.len() == 1 { "," } else { "" };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({dims}{comma}), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend((header.len() as u16).to_le_bytes());
    b.extend(header.as_bytes());
    b.extend(bytes);
    imagemanip_weights::atomic::write(path, &b)
}

pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> std::io::Result<()> {
    write(path, "<f4", shape, &data.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<_>>())
}

pub fn write_u8(path: &Path, shape: &[usize], data: &[u8]) -> std::io::Result<()> {
    write(path, "|u1", shape, data)
}
