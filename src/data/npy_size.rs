//! What an `.npy` header declares, judged against the bytes there are before candle's
//! reader allocates the array: a 100-byte file whose header says shape (10¹², 2) would
//! otherwise ask for 8 TB.

use crate::error::{Error, Result};
use std::io::Read;
use std::path::Path;

/// The longest header read: NumPy's own are a few hundred bytes.
const MAX_HEADER: usize = 1 << 16;

/// `(data bytes declared, bytes per item, the shape as written)` from the start of an
/// `.npy` stream;
/// `None` where it is no header this reads (candle's reader then says why).
fn declared(reader: &mut impl Read) -> Option<(u128, u128, String)> {
    let mut lead = [0u8; 8];
    reader.read_exact(&mut lead).ok()?;
    if &lead[..6] != b"\x93NUMPY" {
        return None;
    }
    let len = match lead[6] {
        1 => {
            let mut n = [0u8; 2];
            reader.read_exact(&mut n).ok()?;
            usize::from(u16::from_le_bytes(n))
        }
        _ => {
            let mut n = [0u8; 4];
            reader.read_exact(&mut n).ok()?;
            usize::try_from(u32::from_le_bytes(n)).ok()?
        }
    };
    if len > MAX_HEADER {
        return None;
    }
    let mut text = vec![0u8; len];
    reader.read_exact(&mut text).ok()?;
    let text = String::from_utf8(text).ok()?;
    let after = |key: &str| text.find(key).map(|i| &text[i + key.len()..]);
    let descr = after("'descr'")?;
    let descr = descr.split('\'').nth(1)?;
    let digits: String = descr
        .chars()
        .rev()
        .take_while(char::is_ascii_digit)
        .collect();
    let item: u128 = digits.chars().rev().collect::<String>().parse().ok()?;
    let shape = after("'shape'")?;
    let open = shape.find('(')?;
    let shape = &shape[open..=open + shape[open..].find(')')?];
    let mut bytes = item;
    for d in shape[1..shape.len() - 1]
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
    {
        bytes = bytes.saturating_mul(d.parse().ok()?);
    }
    Some((bytes, item, shape.to_string()))
}

/// The header bytes an `.npy` stream of this version has before its data.
fn header_len(file: &[u8]) -> u64 {
    match (file.get(6), file.get(8..12)) {
        (Some(1), Some(n)) => 10 + u64::from(u16::from_le_bytes([n[0], n[1]])),
        (Some(_), Some(n)) => 12 + u64::from(u32::from_le_bytes([n[0], n[1], n[2], n[3]])),
        _ => 0,
    }
}

/// Refuses the `.npy` file at `path` if its header declares more data than the file holds.
pub(crate) fn check_file(path: &Path) -> Result<()> {
    let size = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    let mut file = crate::io::open_regular(path, u64::MAX)?;
    let mut head = Vec::new();
    (&mut file)
        .take(MAX_HEADER as u64 + 12)
        .read_to_end(&mut head)
        .map_err(|e| Error::io(path, e))?;
    refuse_long_header(&path.display().to_string(), &head, size)?;
    if let Some((bytes, item, shape)) = declared(&mut head.as_slice()) {
        let held = size.saturating_sub(header_len(&head));
        refuse_beyond(&path.display().to_string(), (bytes, item), &shape, held)?;
    }
    Ok(())
}

/// Refuses an `.npy` stream whose header length runs past its `held` bytes or past any
/// header NumPy writes: candle's reader allocates the length it reads first.
fn refuse_long_header(what: &str, head: &[u8], held: u64) -> Result<()> {
    if !head.starts_with(b"\x93NUMPY") {
        return Ok(());
    }
    let len = header_len(head);
    if len <= held.min(MAX_HEADER as u64 + 12) {
        return Ok(());
    }
    Err(Error::invalid(
        what,
        format!(
            "its header, its lead included, says it is {len} bytes long, in {held} bytes (NumPy writes at most \
             {MAX_HEADER}): a damaged array (nothing was allocated for it)"
        ),
    ))
}

/// Refuses every array of the `.npz` archive at `path` whose header declares more data
/// than the archive's member (and the archive itself) holds.
pub(crate) fn check_archive(path: &Path) -> Result<()> {
    let size = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    let file = crate::io::open_regular(path, u64::MAX)?;
    // Not an archive this reads: candle's reader says why.
    let Ok(mut zip) = zip::ZipArchive::new(std::io::BufReader::new(file)) else {
        return Ok(());
    };
    for i in 0..zip.len() {
        let Ok(mut member) = zip.by_index(i) else {
            continue;
        };
        let member_name = member.name().map(|n| n.into_owned()).unwrap_or_default();
        let name = format!("{} ({member_name})", path.display());
        let held = member.size().min(size);
        let mut head = Vec::new();
        (&mut member)
            .take(MAX_HEADER as u64 + 12)
            .read_to_end(&mut head)
            .map_err(|e| Error::invalid(&name, e.to_string()))?;
        refuse_long_header(&name, &head, held)?;
        if let Some((bytes, item, shape)) = declared(&mut head.as_slice()) {
            let held = held.saturating_sub(header_len(&head));
            refuse_beyond(&name, (bytes, item), &shape, held)?;
        }
    }
    Ok(())
}

/// Refuses `(bytes, item)` declared under `shape` beyond the `held` bytes or, read as
/// `f32` (4 bytes an item whatever the file's dtype), beyond the memory budget.
fn refuse_beyond(what: &str, (bytes, item): (u128, u128), shape: &str, held: u64) -> Result<()> {
    let budget = crate::io::memory_budget();
    let as_f32 = (bytes / item.max(1)) as f64 * 4.0;
    if as_f32 > budget && bytes <= u128::from(held) {
        return Err(Error::invalid(
            what,
            format!(
                "its header declares shape {shape}, {as_f32:.3e} bytes as f32, more than the \
                 {budget:.3e} bytes this process can hold (nothing was allocated)"
            ),
        ));
    }
    if bytes <= u128::from(held) {
        return Ok(());
    }
    Err(Error::invalid(
        what,
        format!(
            "its header declares shape {shape}, {bytes} bytes of data, but only {held} bytes \
             follow: a damaged or truncated array (nothing was allocated for it)"
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(shape: &str, data: usize) -> Vec<u8> {
        let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
        let mut head = dict.into_bytes();
        while (10 + head.len() + 1) % 64 != 0 {
            head.push(b' ');
        }
        head.push(b'\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((head.len() as u16).to_le_bytes());
        out.extend(head);
        out.extend(vec![0u8; data]);
        out
    }

    #[test]
    fn headers_are_read_and_judged_by_the_bytes_behind_them() {
        assert_eq!(
            declared(&mut npy("(3, 2)", 24).as_slice()),
            Some((24, 4, "(3, 2)".into()))
        );
        assert_eq!(
            declared(&mut npy("(5,)", 20).as_slice()),
            Some((20, 4, "(5,)".into()))
        );
        assert_eq!(
            declared(&mut npy("()", 4).as_slice()),
            Some((4, 4, "()".into()))
        );
        assert_eq!(declared(&mut b"not numpy".as_slice()), None);
        let dir = std::env::temp_dir().join(format!("suffice-npy-size-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ok = dir.join("ok.npy");
        std::fs::write(&ok, npy("(3, 2)", 24)).unwrap();
        assert!(check_file(&ok).is_ok());
        let bomb = dir.join("bomb.npy");
        std::fs::write(&bomb, npy("(1000000000000, 2)", 8)).unwrap();
        let e = check_file(&bomb).unwrap_err().to_string();
        assert!(
            e.contains("(1000000000000, 2)") && e.contains("8000000000000 bytes"),
            "{e}"
        );
        let short = dir.join("short.npy");
        std::fs::write(&short, npy("(3, 2)", 20)).unwrap();
        assert!(check_file(&short).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The budget counts items at 4 bytes each (what they take as f32), not the file's
    /// bytes four times over: an f32 array of 0.6 × the budget reads, a u8 one of the
    /// same bytes does not.
    #[test]
    fn the_budget_counts_items_as_f32() {
        let bytes = (crate::io::memory_budget() * 0.6) as u128 / 4 * 4;
        assert!(refuse_beyond("f32", (bytes, 4), "(n,)", u64::MAX).is_ok());
        let e = refuse_beyond("u8", (bytes, 1), "(n,)", u64::MAX)
            .unwrap_err()
            .to_string();
        assert!(e.contains("as f32"), "{e}");
    }
}
