//! Parsing of the plain number lists that the command line and the scenario files take (joint
//! vectors, vertices, CSV rows).

use anyhow::{bail, Context, Result};

/// Parses numbers separated by commas and/or whitespace, requiring every one to be finite.
pub fn parse_numbers(text: &str) -> Result<Vec<f64>> {
    text.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|field| !field.is_empty())
        .map(|field| {
            let v: f64 = field
                .parse()
                .with_context(|| format!("`{field}` is not a number"))?;
            if !v.is_finite() {
                bail!("`{field}` is not a finite number");
            }
            Ok(v)
        })
        .collect()
}

/// Parses exactly `N` numbers (see [`parse_numbers`]).
pub fn parse_array<const N: usize>(text: &str) -> Result<[f64; N]> {
    let values = parse_numbers(text)?;
    values
        .as_slice()
        .try_into()
        .map_err(|_| anyhow::anyhow!("expected {N} numbers, found {}", values.len()))
}

/// True for lines that carry no data: blank, or a comment starting with `#`.
pub fn is_blank_or_comment(line: &str) -> bool {
    let t = line.trim();
    t.is_empty() || t.starts_with('#')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_commas_and_spaces() {
        assert_eq!(
            parse_numbers("1, 2 3,4\t5").unwrap(),
            vec![1.0, 2.0, 3.0, 4.0, 5.0]
        );
        assert_eq!(parse_array::<2>(" -1e-3 ,2.5 ").unwrap(), [-1e-3, 2.5]);
    }

    #[test]
    fn rejects_garbage_and_wrong_counts() {
        assert!(parse_numbers("1 two 3").is_err());
        assert!(parse_numbers("1 NaN").is_err());
        assert!(parse_numbers("inf").is_err());
        let err = parse_array::<3>("1 2").unwrap_err().to_string();
        assert!(err.contains("expected 3 numbers, found 2"), "{err}");
    }
}
