/// C's `%.{prec}e` (`7.070493000000e+02`): Rust's `{:e}` writes `7.070493e2`, which KITTI
/// readers in other languages accept but a byte-compatible writer must not produce.
pub fn c_exp(v: f64, prec: usize) -> String {
    let s = format!("{v:.prec$e}");
    match s.split_once('e') {
        Some((mantissa, exp)) => {
            let e: i32 = exp.parse().unwrap_or(0);
            let sign = if e < 0 { '-' } else { '+' };
            format!("{mantissa}e{sign}{:02}", e.abs())
        }
        None => s, // inf / NaN have no exponent
    }
}

#[cfg(test)]
mod tests {
    use super::c_exp;

    #[test]
    fn matches_c_printf() {
        assert_eq!(c_exp(707.0493, 12), "7.070493000000e+02");
        assert_eq!(c_exp(-0.003454157, 12), "-3.454157000000e-03");
        assert_eq!(c_exp(0.0, 12), "0.000000000000e+00");
        assert_eq!(c_exp(1.0, 6), "1.000000e+00");
    }
}
