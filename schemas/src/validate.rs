//! The checks every configuration's `validate` makes of its numbers, with one wording: the error
//! names the key as the configuration file spells it (`section.key`).

/// Refuses the first of `values` that is not a finite positive number: `"{section}{key} = {v}:
/// must be a positive number"` (`section` with its dot, or empty).
pub fn positive(section: &str, values: &[(&str, f64)]) -> Result<(), String> {
    match values.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
        Some((key, v)) => Err(format!("{section}{key} = {v}: must be a positive number")),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_first_value_that_is_not_positive_is_named() {
        assert_eq!(super::positive("track.", &[("gate", 13.8), ("max_speed", 2.0)]), Ok(()));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = super::positive("track.", &[("gate", 13.8), ("max_speed", bad), ("other", -5.0)]).unwrap_err();
            assert_eq!(e, format!("track.max_speed = {bad}: must be a positive number"));
        }
    }
}
