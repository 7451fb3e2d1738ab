//! A Parquet file written by hand (Thrift compact, one row group, one Snappy data page per
//! `f64` column), so a test can make its footer or its page headers say what it likes:
//! the writers in the `parquet` crate only tell the truth.

/// What the file declares beyond its columns' values.
#[derive(Clone, Copy, Default)]
pub struct Claims {
    /// The footer's row count (the truth: the columns' length).
    pub rows: Option<i64>,
    /// Every page header's size once decompressed (the truth: 8 bytes a value).
    pub page_bytes: Option<i32>,
}

/// The bytes of a Parquet file with `columns` (name, values), each `REQUIRED DOUBLE`.
pub fn file(columns: &[(&str, Vec<f64>)], claims: Claims) -> Vec<u8> {
    let rows = columns.first().map_or(0, |c| c.1.len());
    let mut out = b"PAR1".to_vec();
    let mut chunks = Vec::new();
    for (name, values) in columns {
        let plain: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let snappy = snappy_literal(&plain);
        let mut header = Thrift::default();
        header.i32(1, 0); // DATA_PAGE
        header.i32(2, claims.page_bytes.unwrap_or(plain.len() as i32));
        header.i32(3, snappy.len() as i32);
        header.begin(5); // DataPageHeader
        header.i32(1, values.len() as i32);
        header.i32(2, 0); // PLAIN
        header.i32(3, 3); // RLE levels
        header.i32(4, 3);
        header.end();
        header.stop();
        let offset = out.len() as i64;
        let size = (header.bytes.len() + snappy.len()) as i64;
        out.extend(&header.bytes);
        out.extend(&snappy);
        chunks.push((name.to_string(), offset, size, values.len() as i64));
    }
    let mut meta = Thrift::default();
    meta.i32(1, 1);
    meta.list(2, 12, columns.len() + 1);
    meta.field = 0;
    meta.binary(4, b"schema");
    meta.i32(5, columns.len() as i32);
    meta.stop();
    for (name, _) in columns {
        meta.field = 0;
        meta.i32(1, 5); // DOUBLE
        meta.i32(3, 0); // REQUIRED
        meta.binary(4, name.as_bytes());
        meta.stop();
    }
    meta.field = 2;
    meta.i64(3, claims.rows.unwrap_or(rows as i64));
    meta.list(4, 12, 1);
    meta.field = 0;
    meta.list(1, 12, chunks.len());
    for (name, offset, size, n) in &chunks {
        meta.field = 0;
        meta.i64(2, *offset);
        meta.begin(3); // ColumnMetaData
        meta.i32(1, 5);
        meta.list(2, 5, 2);
        meta.varint(0);
        meta.varint(6); // PLAIN, RLE (zigzag)
        meta.list(3, 8, 1);
        meta.varint(name.len() as u64);
        meta.bytes.extend(name.as_bytes());
        meta.i32(4, 1); // SNAPPY
        meta.i64(5, *n);
        meta.i64(6, *size);
        meta.i64(7, *size);
        meta.i64(9, *offset);
        meta.end();
        meta.stop();
    }
    meta.field = 1;
    meta.i64(2, chunks.iter().map(|c| c.2).sum());
    meta.i64(3, rows as i64);
    meta.stop();
    meta.stop();
    out.extend(&meta.bytes);
    out.extend((meta.bytes.len() as u32).to_le_bytes());
    out.extend(b"PAR1");
    out
}

/// A raw Snappy stream of one literal (the format's simplest valid form).
fn snappy_literal(data: &[u8]) -> Vec<u8> {
    let mut t = Thrift::default();
    t.varint(data.len() as u64);
    let n = data.len() - 1;
    match n {
        0..=59 => t.bytes.push((n as u8) << 2),
        60..=255 => t.bytes.extend([60 << 2, n as u8]),
        _ => t.bytes.extend([61 << 2, n as u8, (n >> 8) as u8]),
    }
    t.bytes.extend(data);
    t.bytes
}

/// Thrift's compact protocol, for writing.
#[derive(Default)]
struct Thrift {
    bytes: Vec<u8>,
    field: i16,
    outer: Vec<i16>,
}

impl Thrift {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.bytes.push(v as u8 | 0x80);
            v >>= 7;
        }
        self.bytes.push(v as u8);
    }
    fn head(&mut self, id: i16, kind: u8) {
        self.bytes.push((((id - self.field) as u8) << 4) | kind);
        self.field = id;
    }
    fn i32(&mut self, id: i16, v: i32) {
        self.head(id, 5);
        self.varint(((v << 1) ^ (v >> 31)) as u32 as u64);
    }
    fn i64(&mut self, id: i16, v: i64) {
        self.head(id, 6);
        self.varint(((v << 1) ^ (v >> 63)) as u64);
    }
    fn binary(&mut self, id: i16, v: &[u8]) {
        self.head(id, 8);
        self.varint(v.len() as u64);
        self.bytes.extend(v);
    }
    fn list(&mut self, id: i16, element: u8, n: usize) {
        self.head(id, 9);
        if n < 15 {
            self.bytes.push(((n as u8) << 4) | element);
        } else {
            self.bytes.push(0xf0 | element);
            self.varint(n as u64);
        }
    }
    fn begin(&mut self, id: i16) {
        self.head(id, 12);
        self.outer.push(self.field);
        self.field = 0;
    }
    fn end(&mut self) {
        self.bytes.push(0);
        self.field = self.outer.pop().unwrap_or(0);
    }
    fn stop(&mut self) {
        self.bytes.push(0);
    }
}
