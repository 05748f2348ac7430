//! Numbers in messages: short whatever their size.

/// `x` for a message: Rust's shortest round-trip form, in scientific notation where that is more than
/// three characters shorter (`1e308`, `1e-300`, `1e9`; plain `{}` would print 309 digits for the
/// first), else plain (`300`, `0.125`, `86400`, `0.0001`).
pub fn compact(x: f64) -> Compact {
    Compact(x)
}

/// See [`compact`].
#[derive(Debug, Clone, Copy)]
pub struct Compact(pub f64);

impl core::fmt::Display for Compact {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        // both forms are exact (shortest round trip); the scientific one only where it is much shorter
        let plain = format!("{}", self.0);
        let sci = format!("{:e}", self.0);
        f.write_str(if sci.len() + 3 < plain.len() {
            &sci
        } else {
            &plain
        })
    }
}

#[cfg(test)]
mod tests {
    use super::compact;

    #[test]
    fn extremes_print_short_and_read_back() {
        for (x, s) in [
            (1e308, "1e308"),
            (-1e-300, "-1e-300"),
            (1e-320, "1e-320"),
            (0.125, "0.125"),
            (300.0, "300"),
            (86400.0, "86400"),
            (1e9, "1e9"),
            (1e6, "1e6"),
            (0.0001, "0.0001"),
            (123456789.0, "123456789"),
            (-0.0, "-0"),
            (f64::INFINITY, "inf"),
        ] {
            assert_eq!(compact(x).to_string(), s);
            if x.is_finite() {
                assert_eq!(s.parse::<f64>().unwrap().to_bits(), x.to_bits());
            }
        }
        assert_eq!(compact(f64::MAX).to_string(), "1.7976931348623157e308");
    }
}
