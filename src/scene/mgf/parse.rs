//! Argument parsing shared by the entity handlers: counts, finite numbers, integers.
//! Messages name the argument by position and quote the token; the caller prefixes the
//! entity keyword and the file:line.

/// Checks that an entity has exactly `n` arguments.
///
/// # Errors
/// "expects N argument(s), got M".
pub fn exactly(args: &[&str], n: usize) -> Result<(), String> {
    if args.len() == n {
        Ok(())
    } else {
        Err(format!(
            "expects {n} argument{}, got {}",
            if n == 1 { "" } else { "s" },
            args.len()
        ))
    }
}

/// Parses argument `i` (0-based) as a finite decimal number. `nan`, `inf`, `infinity` and
/// numbers that overflow (`1e999`) are rejected.
///
/// # Errors
/// "argument K ('tok') is not a number" or "... is not a finite number".
pub fn number(args: &[&str], i: usize) -> Result<f64, String> {
    let tok = args.get(i).copied().unwrap_or("");
    let v: f64 = tok
        .parse()
        .map_err(|_| format!("argument {} ('{tok}') is not a number", i + 1))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!(
            "argument {} ('{tok}') is not a finite number",
            i + 1
        ))
    }
}

/// Parses `N` consecutive arguments starting at `i` as finite numbers.
///
/// # Errors
/// As [`number`].
pub fn numbers<const N: usize>(args: &[&str], i: usize) -> Result<[f64; N], String> {
    let mut out = [0.0; N];
    for (k, o) in out.iter_mut().enumerate() {
        *o = number(args, i + k)?;
    }
    Ok(out)
}

/// Parses argument `i` as an integer.
///
/// # Errors
/// "argument K ('tok') is not an integer".
pub fn integer(args: &[&str], i: usize) -> Result<i64, String> {
    let tok = args.get(i).copied().unwrap_or("");
    tok.parse()
        .map_err(|_| format!("argument {} ('{tok}') is not an integer", i + 1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_must_be_finite() {
        assert_eq!(number(&["1e-5"], 0), Ok(1e-5));
        assert_eq!(number(&[".0254"], 0), Ok(0.0254));
        assert_eq!(number(&["1.342e+04"], 0), Ok(13420.0));
        for bad in ["nan", "NaN", "inf", "-inf", "infinity", "1e999", "-1e400"] {
            assert!(number(&[bad], 0).unwrap_err().contains("finite"), "{bad}");
        }
        assert!(number(&["1,5"], 0).unwrap_err().contains("not a number"));
        assert!(number(&[], 0).is_err());
        assert_eq!(integer(&["2"], 0), Ok(2));
        assert!(integer(&["2.5"], 0).is_err());
        assert!(
            exactly(&["a"], 2)
                .unwrap_err()
                .contains("expects 2 arguments, got 1")
        );
    }
}
