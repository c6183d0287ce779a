//! Packed little-endian fields, read and written in declaration order, as the C
//! structs of `research_interface` lay them out under `#pragma pack(1)`.

/// What is wrong with a message. A datagram or a TCP frame is never trusted: every
/// decode names the first thing that does not fit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("{what}: {have} bytes, need {need}")]
    Short { what: &'static str, need: usize, have: usize },
    #[error("{what}: {have} bytes, expected {expected}")]
    WrongSize { what: &'static str, expected: usize, have: usize },
    #[error("{what}: {have} bytes, more than the largest message ({max})")]
    Oversize { what: &'static str, max: usize, have: usize },
    #[error("unknown {what} code {code}")]
    UnknownCode { what: &'static str, code: u32 },
    #[error("{field}: byte {value} is not a bool (0 or 1)")]
    NotABool { field: &'static str, value: u8 },
    #[error("{field}: {value} is not finite")]
    NonFinite { field: &'static str, value: f64 },
}

/// A field type of the protocol.
pub trait Field: Sized + Copy {
    const SIZE: usize;
    fn put(&self, out: &mut [u8]);
    fn get(bytes: &[u8], field: &'static str) -> Result<Self, WireError>;
    /// All bytes zero (C's value-initialisation), for the first enum variant.
    fn zeroed() -> Self;
    /// The first non-finite value, for floating-point fields.
    fn non_finite(&self) -> Option<f64> {
        None
    }
}

macro_rules! int_field {
    ($($t:ty),*) => {$(
        impl Field for $t {
            const SIZE: usize = std::mem::size_of::<$t>();
            fn put(&self, out: &mut [u8]) {
                out[..Self::SIZE].copy_from_slice(&self.to_le_bytes());
            }
            fn get(bytes: &[u8], _: &'static str) -> Result<Self, WireError> {
                Ok(<$t>::from_le_bytes(bytes[..Self::SIZE].try_into().expect("sized by the caller")))
            }
            fn zeroed() -> Self {
                0
            }
        }
    )*};
}
int_field!(u8, u16, u32, u64, i32);

impl Field for f64 {
    const SIZE: usize = 8;
    fn put(&self, out: &mut [u8]) {
        out[..8].copy_from_slice(&self.to_le_bytes());
    }
    fn get(bytes: &[u8], _: &'static str) -> Result<Self, WireError> {
        Ok(f64::from_le_bytes(bytes[..8].try_into().expect("sized by the caller")))
    }
    fn zeroed() -> Self {
        0.0
    }
    fn non_finite(&self) -> Option<f64> {
        (!self.is_finite()).then_some(*self)
    }
}

impl Field for bool {
    const SIZE: usize = 1;
    fn put(&self, out: &mut [u8]) {
        out[0] = *self as u8;
    }
    fn get(bytes: &[u8], field: &'static str) -> Result<Self, WireError> {
        match bytes[0] {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(WireError::NotABool { field, value }),
        }
    }
    fn zeroed() -> Self {
        false
    }
}

impl<T: Field, const N: usize> Field for [T; N] {
    const SIZE: usize = T::SIZE * N;
    fn put(&self, out: &mut [u8]) {
        for (i, v) in self.iter().enumerate() {
            v.put(&mut out[i * T::SIZE..]);
        }
    }
    fn get(bytes: &[u8], field: &'static str) -> Result<Self, WireError> {
        let mut a = [T::zeroed(); N];
        for (i, v) in a.iter_mut().enumerate() {
            *v = T::get(&bytes[i * T::SIZE..], field)?;
        }
        Ok(a)
    }
    fn zeroed() -> Self {
        [T::zeroed(); N]
    }
    fn non_finite(&self) -> Option<f64> {
        self.iter().find_map(|v| v.non_finite())
    }
}

/// A one-byte or four-byte code of the protocol as a Rust enum: `#[repr]` values,
/// `TryFrom` refusing unknown codes by name.
macro_rules! wire_enum {
    ($(#[$m:meta])* $name:ident : $repr:ty { $($(#[$vm:meta])* $variant:ident = $value:expr),* $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
        #[repr($repr)]
        pub enum $name {
            #[default]
            $($(#[$vm])* $variant = $value),*
        }
        impl TryFrom<$repr> for $name {
            type Error = $crate::protocol::wire::WireError;
            fn try_from(v: $repr) -> Result<Self, $crate::protocol::wire::WireError> {
                match v {
                    $(x if x == $value => Ok(Self::$variant),)*
                    code => Err($crate::protocol::wire::WireError::UnknownCode {
                        what: stringify!($name),
                        code: code as u32,
                    }),
                }
            }
        }
        impl $crate::protocol::wire::Field for $name {
            const SIZE: usize = std::mem::size_of::<$repr>();
            fn put(&self, out: &mut [u8]) {
                (*self as $repr).put(out)
            }
            fn get(bytes: &[u8], field: &'static str) -> Result<Self, $crate::protocol::wire::WireError> {
                Self::try_from(<$repr>::get(bytes, field)?)
            }
            fn zeroed() -> Self {
                Self::default()
            }
        }
    };
}
pub(crate) use wire_enum;

/// A packed struct of the protocol: its fields in declaration order, its size, the
/// codec, and a finiteness check that names the first bad field.
macro_rules! wire_struct {
    ($(#[$m:meta])* $name:ident { $($(#[$fm:meta])* $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$m])*
        #[allow(non_snake_case)]
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct $name {
            $($(#[$fm])* pub $field: $ty),*
        }
        impl Default for $name {
            /// All bytes zero, as C's value-initialised struct.
            fn default() -> Self {
                Self { $($field: <$ty as $crate::protocol::wire::Field>::zeroed()),* }
            }
        }
        impl $crate::protocol::wire::Field for $name {
            const SIZE: usize = 0 $(+ <$ty as $crate::protocol::wire::Field>::SIZE)*;
            fn put(&self, out: &mut [u8]) {
                let mut at = 0;
                $(
                    $crate::protocol::wire::Field::put(&self.$field, &mut out[at..]);
                    at += <$ty as $crate::protocol::wire::Field>::SIZE;
                )*
                let _ = at;
            }
            fn get(bytes: &[u8], _: &'static str) -> Result<Self, $crate::protocol::wire::WireError> {
                let mut at = 0;
                $(
                    let $field = <$ty as $crate::protocol::wire::Field>::get(
                        &bytes[at..],
                        concat!(stringify!($name), ".", stringify!($field)),
                    )?;
                    at += <$ty as $crate::protocol::wire::Field>::SIZE;
                )*
                let _ = at;
                Ok(Self { $($field),* })
            }
            fn zeroed() -> Self {
                Self::default()
            }
            fn non_finite(&self) -> Option<f64> {
                None $(.or_else(|| self.$field.non_finite()))*
            }
        }
        impl $name {
            /// Each field's name, byte offset and size, in order (for the layout test
            /// against the C headers).
            pub fn layout() -> Vec<(&'static str, usize, usize)> {
                let mut at = 0;
                let mut v = Vec::new();
                $(
                    let size = <$ty as $crate::protocol::wire::Field>::SIZE;
                    v.push((stringify!($field), at, size));
                    at += size;
                )*
                let _ = at;
                v
            }
            /// The first field holding NaN or an infinity, by name.
            pub fn check_finite(&self) -> Result<(), $crate::protocol::wire::WireError> {
                $(
                    if let Some(value) = $crate::protocol::wire::Field::non_finite(&self.$field) {
                        return Err($crate::protocol::wire::WireError::NonFinite {
                            field: concat!(stringify!($name), ".", stringify!($field)),
                            value,
                        });
                    }
                )*
                Ok(())
            }
        }
    };
}
pub(crate) use wire_struct;

/// Decode a whole message of exactly `T::SIZE` bytes.
pub fn decode_exact<T: Field>(bytes: &[u8], what: &'static str) -> Result<T, WireError> {
    if bytes.len() != T::SIZE {
        return Err(WireError::WrongSize { what, expected: T::SIZE, have: bytes.len() });
    }
    T::get(bytes, what)
}

/// A whole message: `len` bytes read and `size` in its header, both exactly `need`.
pub fn exact_size(what: &'static str, len: usize, size: u32, need: usize) -> Result<(), WireError> {
    if len != need || size as usize != need {
        return Err(WireError::WrongSize { what, expected: need, have: size as usize });
    }
    Ok(())
}

/// Encode into the front of `out` (at least `T::SIZE` bytes); returns the size.
pub fn encode<T: Field>(v: &T, out: &mut [u8]) -> usize {
    v.put(&mut out[..T::SIZE]);
    T::SIZE
}
