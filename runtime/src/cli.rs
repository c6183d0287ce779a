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

/// A value clap refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ValueError<E> {
    #[error("{0}")]
    Parse(E),
    #[error("{value} {unit}: within (0, {max}]")]
    Range { value: String, unit: &'static str, max: String },
}

/// A positive value up to `max` (a rate, a depth): clap refuses anything else, NaN
/// included, naming the argument (exit 2).
pub fn positive_up_to<T>(
    max: T,
    unit: &'static str,
) -> impl Fn(&str) -> Result<T, ValueError<<T as std::str::FromStr>::Err>> + Clone + Send + Sync + 'static
where
    T: std::str::FromStr + PartialOrd + Default + std::fmt::Display + Copy + Send + Sync + 'static,
    <T as std::str::FromStr>::Err: std::error::Error + Send + Sync + 'static,
{
    move |s: &str| {
        let v: T = s.parse().map_err(ValueError::Parse)?;
        if !(v > T::default() && v <= max) {
            return Err(ValueError::Range { value: v.to_string(), unit, max: max.to_string() });
        }
        Ok(v)
    }
}
