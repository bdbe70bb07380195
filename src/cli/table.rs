//! Output for people: numbers to 4 significant digits, and tables whose columns line up.

/// `x` to 4 significant digits (`0.3312`, `-12.34`, `1234`), in scientific notation when very
/// small or very large; `sign` puts `+` before a positive value.
pub fn sig4(x: f64, sign: bool) -> String {
    digits(x, 4, sign)
}

/// `x` to `n` significant digits.
pub fn digits(x: f64, n: usize, sign: bool) -> String {
    let plus = if sign && x > 0.0 { "+" } else { "" };
    if x == 0.0 || !x.is_finite() {
        return format!("{plus}{x}");
    }
    let magnitude = x.abs().log10().floor() as i64;
    if !(-4..=7).contains(&magnitude) {
        return format!("{plus}{x:.*e}", n.saturating_sub(1));
    }
    let decimals = (n as i64 - 1 - magnitude).max(0) as usize;
    format!("{plus}{x:.decimals$}")
}

/// Rows of cells as lines, columns two spaces apart: the first `left` columns left-aligned
/// (names, text), the others right-aligned (numbers).
pub fn render(rows: &[Vec<String>], left: usize) -> Vec<String> {
    let columns = rows.iter().map(Vec::len).max().unwrap_or(0);
    let width: Vec<usize> = (0..columns)
        .map(|c| {
            rows.iter()
                .filter_map(|r| r.get(c))
                .map(|s| s.chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    rows.iter()
        .map(|r| {
            let cells: Vec<String> = r
                .iter()
                .enumerate()
                .map(|(c, s)| {
                    if c < left {
                        format!("{s:<w$}", w = width[c])
                    } else {
                        format!("{s:>w$}", w = width[c])
                    }
                })
                .collect();
            cells.join("  ").trim_end().to_string()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_significant_digits() {
        assert_eq!(sig4(0.331_24, false), "0.3312");
        assert_eq!(sig4(-12.3456, false), "-12.35");
        assert_eq!(sig4(1234.4, false), "1234");
        assert_eq!(sig4(12_345.0, false), "12345");
        assert_eq!(sig4(0.5, true), "+0.5000");
        assert_eq!(sig4(0.0, false), "0");
        assert_eq!(sig4(1.5e-6, false), "1.500e-6");
        assert_eq!(digits(0.012_34, 2, false), "0.012");
    }

    #[test]
    fn columns_line_up() {
        let rows = vec![
            vec!["policy".to_string(), "reward".to_string()],
            vec!["learned".to_string(), "-12.35".to_string()],
        ];
        assert_eq!(render(&rows, 1), ["policy   reward", "learned  -12.35"]);
    }
}
