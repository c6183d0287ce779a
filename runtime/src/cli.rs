//! Value parsers the command lines share (`imagemanip`, `imagemanip-sim`).

/// A count within `min..=max`: clap refuses anything else, naming the argument (exit 2).
pub fn between<T: TryFrom<u64> + Clone + Send + Sync + 'static>(
    min: u64,
    max: u64,
) -> clap::builder::RangedU64ValueParser<T>
where
    <T as TryFrom<u64>>::Error: std::fmt::Display,
{
    clap::builder::RangedU64ValueParser::<T>::new().range(min..=max)
}

/// A positive value up to `max` (a rate, a depth): clap refuses anything else, NaN
/// included, naming the argument (exit 2).
pub fn positive_up_to<T>(
    max: T,
    unit: &'static str,
) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static
where
    T: std::str::FromStr + PartialOrd + Default + std::fmt::Display + Copy + Send + Sync + 'static,
    <T as std::str::FromStr>::Err: std::fmt::Display,
{
    move |s: &str| {
        let v: T = s.parse().map_err(|e| format!("{e}"))?;
        if !(v > T::default() && v <= max) {
            return Err(format!("{v} {unit}: within (0, {max}]"));
        }
        Ok(v)
    }
}
