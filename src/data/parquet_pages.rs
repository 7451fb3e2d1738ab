//! Parquet page headers judged before the `parquet` crate reads a page: every column
//! chunk inside the file, every page inside its chunk, and no page claiming more bytes
//! than its codec can make of its compressed ones or than this process can hold. The
//! crate itself allocates a page's claimed size first (up to 2 GiB each, from a few bytes
//! of file) and finds out afterwards.

use parquet::basic::Compression;
use parquet::file::metadata::ParquetMetaData;
use std::io::{BufReader, Read, Seek, SeekFrom};

/// The most bytes Snappy decodes from one: a 3-byte copy makes at most 64.
const SNAPPY_EXPANSION: f64 = 64.0 / 3.0;
/// Thrift structs nested deeper than this are refused (no page header nests past 4).
const MAX_DEPTH: usize = 16;
/// A page header longer than this is refused (statistics of one page are tiny).
const MAX_HEADER: u64 = 1 << 20;

/// The sizes a page header declares and the header's own length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PageSizes {
    pub header_len: u64,
    pub uncompressed: i64,
    pub compressed: i64,
}

/// Judges every page of every column chunk of `meta` in `file` (`file_len` bytes) against
/// `budget` bytes of memory; why not, naming the row group, the column and the page.
pub(crate) fn judge<R: Read + Seek>(
    file: &mut R,
    file_len: u64,
    meta: &ParquetMetaData,
    budget: f64,
) -> std::result::Result<(), String> {
    for (g, group) in meta.row_groups().iter().enumerate() {
        for column in group.columns() {
            let at = |what: String| {
                format!(
                    "row group {g}, column `{}`: {what}",
                    column.column_path().string()
                )
            };
            let start = column
                .dictionary_page_offset()
                .unwrap_or(column.data_page_offset());
            let len = column.compressed_size();
            if start < 0 || len < 0 || (start as u64).saturating_add(len as u64) > file_len {
                return Err(at(format!(
                    "the footer puts the chunk at bytes {start}..{} of a {file_len}-byte file",
                    start.saturating_add(len)
                )));
            }
            let (mut pos, end) = (start as u64, start as u64 + len as u64);
            let mut page = 0usize;
            while pos < end {
                file.seek(SeekFrom::Start(pos))
                    .map_err(|e| at(e.to_string()))?;
                let mut input = BufReader::with_capacity(512, &mut *file).take(MAX_HEADER);
                let sizes = read_header(&mut input).map_err(|e| at(format!("page {page}: {e}")))?;
                let left = end - pos - sizes.header_len.min(end - pos);
                let claim = |what: &str| at(format!("page {page}'s header claims {what}"));
                if sizes.compressed < 0 || sizes.compressed as u64 > left {
                    return Err(claim(&format!(
                        "{} compressed bytes where its chunk has {left} left",
                        sizes.compressed
                    )));
                }
                let most = match column.compression() {
                    Compression::SNAPPY => sizes.compressed as f64 * SNAPPY_EXPANSION + 64.0,
                    // No codec: nothing is allocated by the claim; other codecs are refused
                    // by the reader itself (this build decodes Snappy only).
                    _ => f64::INFINITY,
                };
                let uncompressed = sizes.uncompressed as f64;
                if sizes.uncompressed < 0 || uncompressed > most {
                    return Err(claim(&format!(
                        "{} bytes once decompressed, more than its {} Snappy bytes can hold \
                         (at most {most:.0})",
                        sizes.uncompressed, sizes.compressed
                    )));
                }
                if uncompressed.min(most) > budget {
                    return Err(claim(&format!(
                        "{} bytes once decompressed, more than the {budget:.3e} this process \
                         can have",
                        sizes.uncompressed
                    )));
                }
                pos += sizes.header_len + sizes.compressed as u64;
                page += 1;
            }
        }
    }
    Ok(())
}

/// Reads one Thrift-compact `PageHeader` (fields 2 and 3 kept, the rest skipped).
pub(crate) fn read_header(input: &mut impl Read) -> std::result::Result<PageSizes, String> {
    let mut r = Reader { input, read: 0 };
    let (mut uncompressed, mut compressed) = (None, None);
    let mut last = 0i64;
    loop {
        let byte = r.byte()?;
        if byte == 0 {
            break;
        }
        let (kind, delta) = (byte & 0x0f, i64::from(byte >> 4));
        let id = if delta == 0 {
            r.zigzag()?
        } else {
            last + delta
        };
        last = id;
        match (id, kind) {
            (2, 5) => uncompressed = Some(r.zigzag()?),
            (3, 5) => compressed = Some(r.zigzag()?),
            _ => r.skip(kind, 0)?,
        }
    }
    match (uncompressed, compressed) {
        (Some(u), Some(c)) => Ok(PageSizes {
            header_len: r.read,
            uncompressed: u,
            compressed: c,
        }),
        _ => Err("a page header without its sizes".into()),
    }
}

/// Thrift's compact protocol, as far as skipping needs it.
struct Reader<'a, R> {
    input: &'a mut R,
    read: u64,
}

impl<R: Read> Reader<'_, R> {
    fn byte(&mut self) -> std::result::Result<u8, String> {
        let mut b = [0u8];
        self.input
            .read_exact(&mut b)
            .map_err(|_| "the page header runs past its chunk or the file".to_string())?;
        self.read += 1;
        Ok(b[0])
    }

    fn varint(&mut self) -> std::result::Result<u64, String> {
        let mut value = 0u64;
        for shift in (0..70).step_by(7) {
            let b = self.byte()?;
            value |= u64::from(b & 0x7f).checked_shl(shift).unwrap_or(0);
            if b & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err("a varint longer than 10 bytes".into())
    }

    fn zigzag(&mut self) -> std::result::Result<i64, String> {
        let v = self.varint()?;
        Ok((v >> 1) as i64 ^ -((v & 1) as i64))
    }

    fn bytes(&mut self, n: u64) -> std::result::Result<(), String> {
        let got = std::io::copy(&mut (&mut *self.input).take(n), &mut std::io::sink())
            .map_err(|e| e.to_string())?;
        self.read += got;
        if got < n {
            return Err("the page header runs past its chunk or the file".into());
        }
        Ok(())
    }

    /// Skips one value of compact type `kind`.
    fn skip(&mut self, kind: u8, depth: usize) -> std::result::Result<(), String> {
        if depth > MAX_DEPTH {
            return Err(format!("a page header nested deeper than {MAX_DEPTH}"));
        }
        match kind {
            1 | 2 => Ok(()),
            3 => self.bytes(1),
            4..=6 => self.varint().map(|_| ()),
            7 => self.bytes(8),
            8 => {
                let n = self.varint()?;
                self.bytes(n)
            }
            9 | 10 => {
                let head = self.byte()?;
                let n = match head >> 4 {
                    15 => self.varint()?,
                    n => u64::from(n),
                };
                let element = head & 0x0f;
                for _ in 0..n {
                    match element {
                        1 | 2 => self.bytes(1)?,
                        e => self.skip(e, depth + 1)?,
                    }
                }
                Ok(())
            }
            11 => {
                let n = self.varint()?;
                if n > 0 {
                    let types = self.byte()?;
                    for _ in 0..n {
                        self.skip(types >> 4, depth + 1)?;
                        self.skip(types & 0x0f, depth + 1)?;
                    }
                }
                Ok(())
            }
            12 => {
                loop {
                    let byte = self.byte()?;
                    if byte == 0 {
                        return Ok(());
                    }
                    if byte >> 4 == 0 {
                        self.zigzag()?; // a long-form field id
                    }
                    self.skip(byte & 0x0f, depth + 1)?;
                }
            }
            other => Err(format!("a Thrift value of unknown type {other}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A header with a type, both sizes and a nested data-page struct: the sizes come
    /// back and the length counts every byte.
    #[test]
    fn a_compact_header_gives_its_sizes_and_length() {
        // type=0 (i32), uncompressed=2^31-1, compressed=20, then struct 5 {num_values=5}.
        let mut h = vec![0x15, 0x00, 0x15];
        h.extend([0xfe, 0xff, 0xff, 0xff, 0x0f]);
        h.extend([0x15, 40, 0x2c, 0x15, 10, 0x00, 0x00]);
        let s = read_header(&mut h.as_slice()).unwrap();
        assert_eq!((s.uncompressed, s.compressed), (i32::MAX as i64, 20));
        assert_eq!(s.header_len, h.len() as u64);
        assert!(read_header(&mut &h[..h.len() - 1]).is_err(), "cut short");
    }

    /// Lists nested past the depth limit are refused, not followed down the stack.
    #[test]
    fn deep_nesting_is_refused() {
        let mut h = vec![0x19];
        h.extend(std::iter::repeat_n(0x19, 10_000));
        let e = read_header(&mut h.as_slice()).unwrap_err();
        assert!(e.contains("deeper"), "{e}");
    }
}
