//! Enumerations that travel as one `u8` code: declared once, with their codes and names, by
//! [`wire_codes!`].
//!
//! A payload keeps such a field as a raw `u8` (a corrupt or newer code must not be undefined
//! behaviour in a `#[repr(C)]` sample), and its reader decodes it with `from_code`, getting
//! `None` for a code this build does not know. Writing the variant list, the decoder and the
//! names by hand for every enum is three lists that can drift apart; the macro writes all three
//! from one.

/// Declares a `#[repr(u8)]` enumeration with `ALL` (every value in code order), `from_code`
/// (the inverse of `code`; `None` for an unknown code), `code`, `name` (lower case, as in
/// logs, CSV files and recordings) and `from_name`, from one list of `Variant = code => "name"`.
macro_rules! wire_codes {
    (
        $(#[$meta:meta])*
        pub enum $enum:ident {
            $( $(#[$variant_meta:meta])* $variant:ident = $code:literal => $name:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u8)]
        pub enum $enum {
            $( $(#[$variant_meta])* $variant = $code, )+
        }

        impl $enum {
            /// Every value, in code order.
            pub const ALL: &'static [Self] = &[$(Self::$variant),+];

            /// Decodes a wire code; `None` for codes this build does not know.
            pub fn from_code(code: u8) -> Option<Self> {
                match code {
                    $( $code => Some(Self::$variant), )+
                    _ => None,
                }
            }

            /// The wire code.
            pub fn code(self) -> u8 {
                self as u8
            }

            /// Lower-case name, as used in logs, CSV files and recordings.
            pub fn name(self) -> &'static str {
                match self {
                    $( Self::$variant => $name, )+
                }
            }

            /// The value of a name (the inverse of `name`), as a CSV file or a recording has it.
            pub fn from_name(name: &str) -> Option<Self> {
                Self::ALL.iter().copied().find(|v| v.name() == name)
            }
        }
    };
}

pub(crate) use wire_codes;
