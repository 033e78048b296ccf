//! A CSV record as JSON objects, one per row, for plotting: the columns of a family
//! (`y_a0`, `y_a1`, …) become one array (`y_a`), numbers stay numbers (integers as
//! integers, non-finite ones `null`), anything else stays a string. Every column of the file is kept, so columns
//! added later appear without a change here.

use std::path::Path;

use anyhow::{Context, Result};
use serde_json::{Map, Value, json};

/// Where a column goes in the row's object.
#[derive(Debug, Clone, PartialEq)]
enum Slot {
    /// A field of its own.
    Scalar(String),
    /// Entry `index` of the array field `name`.
    Entry { name: String, index: usize },
}

/// The columns of a CSV file and its rows.
#[derive(Debug, Default)]
pub struct Table {
    slots: Vec<Slot>,
    /// Array fields and their lengths, in order of first appearance.
    arrays: Vec<(String, usize)>,
    rows: Vec<csv::StringRecord>,
}

/// `name<digits>` split into (name, index).
fn family(h: &str) -> Option<(&str, usize)> {
    let cut = h.trim_end_matches(|c: char| c.is_ascii_digit());
    if cut.is_empty() || cut.len() == h.len() {
        return None;
    }
    h[cut.len()..].parse().ok().map(|i| (cut, i))
}

/// The slot of each header: a family becomes an array only if its indices are exactly
/// 0..n and no scalar column has its name.
fn slots(headers: &[&str]) -> (Vec<Slot>, Vec<(String, usize)>) {
    let mut arrays: Vec<(String, Vec<usize>)> = Vec::new();
    for h in headers {
        if let Some((name, i)) = family(h) {
            match arrays.iter_mut().find(|(n, _)| n == name) {
                Some((_, v)) => v.push(i),
                None => arrays.push((name.to_string(), vec![i])),
            }
        }
    }
    arrays.retain(|(name, idx)| {
        let mut s = idx.clone();
        s.sort_unstable();
        s.iter().enumerate().all(|(k, &i)| k == i) && !headers.contains(&name.as_str())
    });
    let slots = headers
        .iter()
        .map(|h| match family(h) {
            Some((name, index)) if arrays.iter().any(|(n, _)| n == name) => Slot::Entry {
                name: name.to_string(),
                index,
            },
            _ => Slot::Scalar((*h).to_string()),
        })
        .collect();
    let arrays = arrays.into_iter().map(|(n, v)| (n, v.len())).collect();
    (slots, arrays)
}

fn value(s: &str) -> Value {
    let s = s.trim();
    if let Ok(i) = s.parse::<i64>() {
        return json!(i);
    }
    match s.parse::<f64>() {
        Ok(v) => json!(v.is_finite().then_some(v)),
        Err(_) if s.is_empty() => Value::Null,
        Err(_) => json!(s),
    }
}

impl Table {
    /// Reads `path`; a torn last line (after a crash) ends the read.
    pub fn read(path: &Path) -> Result<Table> {
        let mut rd = csv::ReaderBuilder::new()
            .flexible(true)
            .from_path(path)
            .with_context(|| format!("open {}", path.display()))?;
        let h = rd.headers()?.clone();
        let headers: Vec<&str> = h.iter().collect();
        let (slots, arrays) = slots(&headers);
        let rows = rd.records().map_while(Result::ok).collect();
        Ok(Table {
            slots,
            arrays,
            rows,
        })
    }

    /// Number of data rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True without data rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The number in column `name` of row `i` (NaN if absent or not a number).
    pub fn number(&self, i: usize, name: &str) -> f64 {
        self.slots
            .iter()
            .position(|s| *s == Slot::Scalar(name.to_string()))
            .and_then(|c| self.rows.get(i)?.get(c))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(f64::NAN)
    }

    /// Row `i` as a JSON object.
    pub fn object(&self, i: usize) -> Value {
        let mut m = Map::new();
        for (name, n) in &self.arrays {
            m.insert(name.clone(), Value::Array(vec![Value::Null; *n]));
        }
        let Some(row) = self.rows.get(i) else {
            return Value::Object(m);
        };
        for (slot, cell) in self.slots.iter().zip(row.iter()) {
            match slot {
                Slot::Scalar(name) => {
                    m.insert(name.clone(), value(cell));
                }
                Slot::Entry { name, index } => {
                    if let Some(Value::Array(a)) = m.get_mut(name) {
                        a[*index] = value(cell);
                    }
                }
            }
        }
        Value::Object(m)
    }

    /// The JSON schema of [`Table::object`] titled `title`: arrays of numbers, and
    /// scalars that are numbers or strings (e.g. a status name).
    pub fn schema(&self, title: &str, description: &str) -> Value {
        let mut props = Map::new();
        for slot in &self.slots {
            match slot {
                Slot::Scalar(name) => {
                    props.insert(
                        name.clone(),
                        json!({ "type": ["number", "string", "null"] }),
                    );
                }
                Slot::Entry { name, .. } => {
                    props.insert(
                        name.clone(),
                        json!({ "type": "array", "items": { "type": ["number", "null"] } }),
                    );
                }
            }
        }
        json!({ "title": title, "description": description, "type": "object", "properties": props })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn families_become_arrays_and_other_columns_stay() {
        let dir = std::env::temp_dir().join(format!("tmpc-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.csv");
        std::fs::write(
            &p,
            "seq,status,y_a0,y_a1,p99,p1,u0,u1\n3,optimal,0.5,nan,7,8,1e-3,\n4,safe_stop,1,2",
        )
        .unwrap();
        let t = Table::read(&p).unwrap();
        assert_eq!(t.len(), 2);
        let o = t.object(0);
        assert_eq!(o["seq"], 3);
        assert_eq!(o["status"], "optimal");
        assert_eq!(o["y_a"], json!([0.5, null]));
        assert_eq!(o["u"], json!([0.001, null]));
        // `p99`, `p1`: not indices 0..n, kept as scalars.
        assert_eq!(o["p99"], 7);
        assert_eq!(o["p1"], 8);
        // A short row leaves its missing entries null.
        assert_eq!(t.object(1)["u"], json!([null, null]));
        assert_eq!(t.number(1, "seq"), 4.0);
        let s = t.schema("T", "d");
        assert_eq!(s["properties"]["y_a"]["type"], "array");
        assert!(s["properties"]["status"].is_object());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
