//! The JSON-lines QP format of `teleop qp` (described in `docs/file-formats.md`): one QP a
//! line, `{"n","m","H","g","A","lbA","ubA","lb","ub"}`, matrices dense row-major (a flat list or
//! a list of rows), `null` for an absent bound (or for a whole absent bound vector).
//! Other fields are allowed; `name` and `ref_obj` (reference optimal objective) are kept.

use anyhow::{anyhow, bail, Context, Result};
use serde_json::{Map, Value};
use std::io::BufRead;
use std::path::Path;
use teleop_core::mpc::MpcQpSolver;
use teleop_core::qp::{DimensionError, QpProblem};

/// One QP as read from a line: dense row-major data, absent bounds as ±∞.
#[derive(Clone, Debug, PartialEq)]
pub struct QpRecord {
    /// The `name` field, if present.
    pub name: Option<String>,
    /// Number of variables.
    pub n: usize,
    /// Number of general constraint rows.
    pub m: usize,
    /// Hessian, n×n row-major.
    pub h: Vec<f64>,
    /// Linear cost, length n.
    pub g: Vec<f64>,
    /// Constraint matrix, m×n row-major.
    pub a: Vec<f64>,
    /// Row lower bounds (−∞ = absent), length m.
    pub lb_a: Vec<f64>,
    /// Row upper bounds (+∞ = absent), length m.
    pub ub_a: Vec<f64>,
    /// Variable lower bounds (−∞ = absent), length n.
    pub lb: Vec<f64>,
    /// Variable upper bounds (+∞ = absent), length n.
    pub ub: Vec<f64>,
    /// The `ref_obj` field (reference optimal ½xᵀHx + gᵀx), if present.
    pub ref_obj: Option<f64>,
}

impl QpRecord {
    /// ½xᵀHx + gᵀx.
    pub fn objective(&self, x: &[f64]) -> f64 {
        let n = self.n;
        let mut f = 0.0;
        for i in 0..n {
            let hx: f64 = (0..n).map(|j| self.h[i * n + j] * x[j]).sum();
            f += x[i] * (0.5 * hx + self.g[i]);
        }
        f
    }

    /// Copies the record into solver storage (sets the dimensions first; H as its symmetric
    /// part, which the solver needs).
    pub fn load_into<const N: usize, const M: usize>(
        &self,
        p: &mut QpProblem<N, M>,
    ) -> std::result::Result<(), DimensionError> {
        p.set_dims(self.n, self.m)?;
        let n = self.n;
        // The solver reads H's lower triangle: give it the symmetric part.
        for i in 0..n {
            for j in 0..n {
                // Halved first: the sum of two entries near f64::MAX would overflow.
                p.h[i][j] = 0.5 * self.h[i * n + j] + 0.5 * self.h[j * n + i];
            }
        }
        p.g[..n].copy_from_slice(&self.g);
        for i in 0..self.m {
            p.a[i][..n].copy_from_slice(&self.a[i * n..(i + 1) * n]);
        }
        p.lb_a[..self.m].copy_from_slice(&self.lb_a);
        p.ub_a[..self.m].copy_from_slice(&self.ub_a);
        p.lb[..n].copy_from_slice(&self.lb);
        p.ub[..n].copy_from_slice(&self.ub);
        Ok(())
    }

    /// The record as one JSON object (absent bounds as `null`).
    pub fn to_json(&self) -> Value {
        let bound = |v: &[f64]| -> Value {
            Value::Array(
                v.iter()
                    .map(|&b| {
                        if b.is_finite() {
                            Value::from(b)
                        } else {
                            Value::Null
                        }
                    })
                    .collect(),
            )
        };
        let mut o = Map::new();
        if let Some(name) = &self.name {
            o.insert("name".into(), Value::from(name.clone()));
        }
        o.insert("n".into(), Value::from(self.n));
        o.insert("m".into(), Value::from(self.m));
        o.insert("H".into(), Value::from(self.h.clone()));
        o.insert("g".into(), Value::from(self.g.clone()));
        o.insert("A".into(), Value::from(self.a.clone()));
        o.insert("lbA".into(), bound(&self.lb_a));
        o.insert("ubA".into(), bound(&self.ub_a));
        o.insert("lb".into(), bound(&self.lb));
        o.insert("ub".into(), bound(&self.ub));
        if let Some(r) = self.ref_obj {
            o.insert("ref_obj".into(), Value::from(r));
        }
        Value::Object(o)
    }
}

/// Parses one line of the format. Errors name the offending field.
pub fn parse_line(line: &str) -> Result<QpRecord> {
    let v: Value = serde_json::from_str(line).context("not valid JSON")?;
    let o = v.as_object().ok_or_else(|| anyhow!("not a JSON object"))?;
    let n = dim(o, "n")?;
    let m = dim(o, "m")?;
    let h = matrix(o, "H", n, n, true)?;
    let g = numbers(o, "g", n, true)?;
    let a = matrix(o, "A", m, n, m > 0)?;
    let lb_a = bounds(o, "lbA", m, f64::NEG_INFINITY)?;
    let ub_a = bounds(o, "ubA", m, f64::INFINITY)?;
    let lb = bounds(o, "lb", n, f64::NEG_INFINITY)?;
    let ub = bounds(o, "ub", n, f64::INFINITY)?;
    let name = match o.get("name") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) => Some(s.clone()),
        Some(other) => Some(other.to_string()),
    };
    let ref_obj = o.get("ref_obj").and_then(Value::as_f64);
    Ok(QpRecord {
        name,
        n,
        m,
        h,
        g,
        a,
        lb_a,
        ub_a,
        lb,
        ub,
        ref_obj,
    })
}

/// Reads every QP of a JSONL stream; blank lines are skipped. Errors name the line.
pub fn read_all(reader: impl BufRead) -> Result<Vec<QpRecord>> {
    let mut out = Vec::new();
    for (k, line) in reader.lines().enumerate() {
        let line = line.with_context(|| format!("line {}: read failed", k + 1))?;
        if line.trim().is_empty() {
            continue;
        }
        out.push(parse_line(&line).with_context(|| format!("line {}", k + 1))?);
    }
    Ok(out)
}

/// Reads every QP of a JSONL file.
pub fn read_file(path: &Path) -> Result<Vec<QpRecord>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    read_all(std::io::BufReader::new(file)).with_context(|| format!("in {}", path.display()))
}

/// Largest `n` or `m` a line may declare: far beyond any solver's capacity, small enough that
/// the absent bounds it implies can be stored (a line declaring 10¹⁵ rows crashed the
/// reader allocating them).
const MAX_DIMENSION: u64 = 1 << 20;

fn dim(o: &Map<String, Value>, key: &str) -> Result<usize> {
    let v = o.get(key).ok_or_else(|| anyhow!("field `{key}` missing"))?;
    let d = v
        .as_u64()
        .ok_or_else(|| anyhow!("field `{key}` must be a non-negative integer, got {v}"))?;
    if d > MAX_DIMENSION {
        bail!("field `{key}` is {d}, beyond the {MAX_DIMENSION} any QP here can have");
    }
    Ok(d as usize)
}

fn number(v: &Value, key: &str, idx: usize) -> Result<f64> {
    v.as_f64()
        .ok_or_else(|| anyhow!("field `{key}`[{idx}] must be a number, got {v}"))
}

/// A vector of exactly `len` numbers. A missing field is an error when `required`,
/// otherwise zeros (only used for `A` with m = 0).
fn numbers(o: &Map<String, Value>, key: &str, len: usize, required: bool) -> Result<Vec<f64>> {
    let Some(arr) = list(o, key, len)? else {
        if required && len > 0 {
            bail!("field `{key}` missing");
        }
        return Ok(vec![0.0; len]);
    };
    arr.iter()
        .enumerate()
        .map(|(i, x)| number(x, key, i))
        .collect()
}

/// The list in field `key`, checked to hold `len` entries; `None` when the field is
/// missing or `null`.
fn list<'a>(o: &'a Map<String, Value>, key: &str, len: usize) -> Result<Option<&'a Vec<Value>>> {
    let Some(v) = o.get(key).filter(|v| !v.is_null()) else {
        return Ok(None);
    };
    let arr = v
        .as_array()
        .ok_or_else(|| anyhow!("field `{key}` must be a list"))?;
    if arr.len() != len {
        bail!("field `{key}` has {} entries, expected {len}", arr.len());
    }
    Ok(Some(arr))
}

/// A rows×cols matrix given flat (row-major) or as a list of rows.
fn matrix(
    o: &Map<String, Value>,
    key: &str,
    rows: usize,
    cols: usize,
    required: bool,
) -> Result<Vec<f64>> {
    let Some(v) = o.get(key).filter(|v| !v.is_null()) else {
        if required && rows * cols > 0 {
            bail!("field `{key}` missing");
        }
        return Ok(vec![0.0; rows * cols]);
    };
    let arr = v
        .as_array()
        .ok_or_else(|| anyhow!("field `{key}` must be a list"))?;
    if arr.first().is_some_and(Value::is_array) {
        if arr.len() != rows {
            bail!("field `{key}` has {} rows, expected {rows}", arr.len());
        }
        let mut out = Vec::with_capacity(rows * cols);
        for (i, row) in arr.iter().enumerate() {
            let row = row
                .as_array()
                .ok_or_else(|| anyhow!("field `{key}` row {i} must be a list"))?;
            if row.len() != cols {
                bail!(
                    "field `{key}` row {i} has {} entries, expected {cols}",
                    row.len()
                );
            }
            for (j, x) in row.iter().enumerate() {
                out.push(number(x, key, i * cols + j)?);
            }
        }
        return Ok(out);
    }
    if arr.len() != rows * cols {
        bail!(
            "field `{key}` has {} entries, expected {rows}×{cols} = {}",
            arr.len(),
            rows * cols
        );
    }
    arr.iter()
        .enumerate()
        .map(|(i, x)| number(x, key, i))
        .collect()
}

/// Bounds: a list with `null` for absent entries, or `null`/missing for all absent.
fn bounds(o: &Map<String, Value>, key: &str, len: usize, absent: f64) -> Result<Vec<f64>> {
    let Some(arr) = list(o, key, len)? else {
        return Ok(vec![absent; len]);
    };
    arr.iter()
        .enumerate()
        .map(|(i, x)| {
            if x.is_null() {
                Ok(absent)
            } else {
                number(x, key, i)
            }
        })
        .collect()
}

/// The QP in the solver as a `teleop qp` record.
pub fn record_of(solver: &MpcQpSolver, name: String) -> QpRecord {
    let p = solver.problem();
    let (n, m) = (p.n(), p.m());
    QpRecord {
        name: Some(name),
        n,
        m,
        h: (0..n).flat_map(|r| p.h[r][..n].to_vec()).collect(),
        g: p.g[..n].to_vec(),
        a: (0..m).flat_map(|r| p.a[r][..n].to_vec()).collect(),
        lb_a: p.lb_a[..m].to_vec(),
        ub_a: p.ub_a[..m].to_vec(),
        lb: p.lb[..n].to_vec(),
        ub: p.ub[..n].to_vec(),
        ref_obj: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_nulls_nested_rows_and_extra_fields() {
        let line = r#"{"name":"t","source":"x","n":2,"m":1,"H":[[2,0],[0,2]],"g":[1,-1],
            "A":[1,1],"lbA":[null],"ubA":[3],"lb":null,"ub":[1,null],"ref_obj":-0.5}"#;
        let r = parse_line(&line.replace('\n', " ")).unwrap();
        assert_eq!(r.name.as_deref(), Some("t"));
        assert_eq!(r.h, vec![2.0, 0.0, 0.0, 2.0]);
        assert_eq!(r.lb_a, vec![f64::NEG_INFINITY]);
        assert_eq!(r.lb, vec![f64::NEG_INFINITY; 2]);
        assert_eq!(r.ub, vec![1.0, f64::INFINITY]);
        assert_eq!(r.ref_obj, Some(-0.5));
        let back = parse_line(&r.to_json().to_string()).unwrap();
        assert_eq!(back, r);
    }

    #[test]
    fn errors_name_the_line_and_field() {
        let text =
            "{\"n\":1,\"m\":0,\"H\":[1],\"g\":[0]}\n{\"n\":1,\"m\":0,\"H\":[1,2],\"g\":[0]}\n";
        let err = read_all(text.as_bytes()).unwrap_err();
        let msg = format!("{err:#}");
        assert!(msg.contains("line 2") && msg.contains("`H`"), "{msg}");
        let err = read_all("garbage\n".as_bytes()).unwrap_err();
        assert!(format!("{err:#}").contains("line 1"));
    }
}
