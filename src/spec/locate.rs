//! Turning a field path or a byte offset into a line and column of the spec text.

use toml::de::{DeTable, DeValue};

/// The largest char boundary of `text` at or below `offset`.
pub fn floor_char(text: &str, offset: usize) -> usize {
    let mut o = offset.min(text.len());
    while !text.is_char_boundary(o) {
        o -= 1;
    }
    o
}

/// 1-based `(line, column)` of byte `offset` in `text` (the column counts bytes).
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = floor_char(text, offset);
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map_or(offset, |nl| offset - nl - 1) + 1;
    (line, col)
}

enum Seg<'a> {
    Key(&'a str),
    Index(usize),
}

fn segments(path: &str) -> Vec<Seg<'_>> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let (key, rest) = part.split_once('[').map_or((part, ""), |(k, r)| (k, r));
        if !key.is_empty() {
            out.push(Seg::Key(key));
        }
        for idx in rest.split('[') {
            if let Ok(i) = idx.trim_end_matches(']').parse() {
                out.push(Seg::Index(i));
            }
        }
    }
    out
}

/// The byte offset of the value at `path` (`solver.primal.lr`, `problem.constraints[1].epsilon`),
/// or of the deepest table on the way that exists.
pub fn offset_of(text: &str, path: &str) -> usize {
    let Ok(root) = DeTable::parse(text) else {
        return 0;
    };
    let mut best = 0;
    let mut table: Option<&DeTable> = Some(root.get_ref());
    let mut value: Option<&DeValue> = None;
    for seg in segments(path) {
        match seg {
            Seg::Key(k) => {
                let t = table.or_else(|| value.and_then(|v| v.as_table()));
                let Some((key, v)) =
                    t.and_then(|t| t.iter().find(|(key, _)| key.get_ref().as_ref() == k))
                else {
                    return best;
                };
                best = key.span().start;
                value = Some(v.get_ref());
                table = None;
            }
            Seg::Index(i) => {
                let Some(item) = value
                    .and_then(|v| v.as_array())
                    .and_then(|a| a.as_ref().get(i))
                else {
                    return best;
                };
                best = item.span().start;
                value = Some(item.get_ref());
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_nested_fields() {
        let text = "name = \"x\"\n[solver]\nbatch_size = 4\nprimal = { kind = \"adam\", lr = -1 }\n\n[[problem.constraints]]\nname = \"a\"\n\n[[problem.constraints]]\nname = \"b\"\nepsilon = -2\n";
        assert_eq!(line_col(text, offset_of(text, "solver.primal.lr")), (4, 27));
        assert_eq!(
            line_col(text, offset_of(text, "problem.constraints[1].epsilon")).0,
            11
        );
        assert_eq!(line_col(text, offset_of(text, "solver.batch_size")), (3, 1));
        // A missing field points at the table that should hold it.
        assert_eq!(line_col(text, offset_of(text, "solver.steps")).0, 2);
    }
}
