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
