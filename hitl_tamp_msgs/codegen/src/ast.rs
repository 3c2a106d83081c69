//! The parsed form of ROS 2 interface files (`.msg`, `.srv`, `.action`).
//!
//! The types mirror the ROS 2 interface definition grammar: a file holds one or more *sections*
//! (one for a message, request/response for a service, goal/result/feedback for an action); a
//! section holds constants and fields; a field has a type, an optional default value and the
//! comments that document it.

use std::fmt;
use std::path::PathBuf;

/// A position in an interface file, 1-based.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Location {
    /// Line number, starting at 1.
    pub line: usize,
    /// Column (in characters), starting at 1.
    pub column: usize,
}

/// The primitive types of the ROS 2 interface grammar.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PrimitiveType {
    /// `bool`
    Bool,
    /// `byte` (an opaque octet; Rust `u8`)
    Byte,
    /// `char` (in ROS 2 an 8-bit unsigned value; Rust `u8`)
    Char,
    /// `float32`
    Float32,
    /// `float64`
    Float64,
    /// `int8`
    Int8,
    /// `uint8`
    UInt8,
    /// `int16`
    Int16,
    /// `uint16`
    UInt16,
    /// `int32`
    Int32,
    /// `uint32`
    UInt32,
    /// `int64`
    Int64,
    /// `uint64`
    UInt64,
}

impl PrimitiveType {
    /// All primitive types, in the order the ROS 2 documentation lists them.
    pub const ALL: [PrimitiveType; 13] = [
        PrimitiveType::Bool,
        PrimitiveType::Byte,
        PrimitiveType::Char,
        PrimitiveType::Float32,
        PrimitiveType::Float64,
        PrimitiveType::Int8,
        PrimitiveType::UInt8,
        PrimitiveType::Int16,
        PrimitiveType::UInt16,
        PrimitiveType::Int32,
        PrimitiveType::UInt32,
        PrimitiveType::Int64,
        PrimitiveType::UInt64,
    ];

    /// The name of the type in interface files.
    pub fn idl_name(self) -> &'static str {
        match self {
            PrimitiveType::Bool => "bool",
            PrimitiveType::Byte => "byte",
            PrimitiveType::Char => "char",
            PrimitiveType::Float32 => "float32",
            PrimitiveType::Float64 => "float64",
            PrimitiveType::Int8 => "int8",
            PrimitiveType::UInt8 => "uint8",
            PrimitiveType::Int16 => "int16",
            PrimitiveType::UInt16 => "uint16",
            PrimitiveType::Int32 => "int32",
            PrimitiveType::UInt32 => "uint32",
            PrimitiveType::Int64 => "int64",
            PrimitiveType::UInt64 => "uint64",
        }
    }

    /// Looks a primitive type up by its interface-file name.
    pub fn from_idl_name(name: &str) -> Option<PrimitiveType> {
        PrimitiveType::ALL
            .into_iter()
            .find(|p| p.idl_name() == name)
    }

    /// The Rust type the generator maps this primitive to.
    pub fn rust_name(self) -> &'static str {
        match self {
            PrimitiveType::Bool => "bool",
            PrimitiveType::Byte | PrimitiveType::Char | PrimitiveType::UInt8 => "u8",
            PrimitiveType::Float32 => "f32",
            PrimitiveType::Float64 => "f64",
            PrimitiveType::Int8 => "i8",
            PrimitiveType::Int16 => "i16",
            PrimitiveType::UInt16 => "u16",
            PrimitiveType::Int32 => "i32",
            PrimitiveType::UInt32 => "u32",
            PrimitiveType::Int64 => "i64",
            PrimitiveType::UInt64 => "u64",
        }
    }

    /// The inclusive range of an integer type (`byte` and `char` are 0..=255), or `None` for
    /// `bool` and the floating-point types.
    pub fn integer_range(self) -> Option<(i128, i128)> {
        match self {
            PrimitiveType::Byte | PrimitiveType::Char | PrimitiveType::UInt8 => {
                Some((0, u8::MAX.into()))
            }
            PrimitiveType::Int8 => Some((i8::MIN.into(), i8::MAX.into())),
            PrimitiveType::Int16 => Some((i16::MIN.into(), i16::MAX.into())),
            PrimitiveType::UInt16 => Some((0, u16::MAX.into())),
            PrimitiveType::Int32 => Some((i32::MIN.into(), i32::MAX.into())),
            PrimitiveType::UInt32 => Some((0, u32::MAX.into())),
            PrimitiveType::Int64 => Some((i64::MIN.into(), i64::MAX.into())),
            PrimitiveType::UInt64 => Some((0, u64::MAX.into())),
            PrimitiveType::Bool | PrimitiveType::Float32 | PrimitiveType::Float64 => None,
        }
    }

    /// Whether this is `float32` or `float64`.
    pub fn is_float(self) -> bool {
        matches!(self, PrimitiveType::Float32 | PrimitiveType::Float64)
    }

    /// Whether a sequence of this type is a byte buffer (`uint8`, `byte`, `char`), serialized
    /// with the bulk fast path.
    pub fn is_octet(self) -> bool {
        matches!(
            self,
            PrimitiveType::Byte | PrimitiveType::Char | PrimitiveType::UInt8
        )
    }
}

/// A reference to a message type by name, as written in the file.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TypeRef {
    /// The package, when written as `pkg/Type`; `None` for a same-package `Type`.
    pub package: Option<String>,
    /// The type name (UpperCamelCase).
    pub name: String,
}

impl fmt::Display for TypeRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.package {
            Some(p) => write!(f, "{p}/{}", self.name),
            None => f.write_str(&self.name),
        }
    }
}

/// The element type of a field, before any array suffix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BaseType {
    /// A primitive type.
    Primitive(PrimitiveType),
    /// `string` or `string<=N`: UTF-8 text, optionally bounded to `max_bytes` bytes.
    String {
        /// The bound `N` of `string<=N`, in bytes.
        max_bytes: Option<u64>,
    },
    /// `wstring` or `wstring<=N`: wide text, optionally bounded to `max_units` UTF-16 units.
    WString {
        /// The bound `N` of `wstring<=N`, in UTF-16 code units.
        max_units: Option<u64>,
    },
    /// A nested message type.
    Named(TypeRef),
}

impl fmt::Display for BaseType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BaseType::Primitive(p) => f.write_str(p.idl_name()),
            BaseType::String { max_bytes: None } => f.write_str("string"),
            BaseType::String { max_bytes: Some(n) } => write!(f, "string<={n}"),
            BaseType::WString { max_units: None } => f.write_str("wstring"),
            BaseType::WString { max_units: Some(n) } => write!(f, "wstring<={n}"),
            BaseType::Named(t) => t.fmt(f),
        }
    }
}

/// Whether, and how, a field is an array.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArrayKind {
    /// Not an array.
    Single,
    /// `T[N]`: exactly `N` elements (CDR: no length prefix).
    Fixed(u64),
    /// `T[<=N]`: a sequence of at most `N` elements.
    Bounded(u64),
    /// `T[]`: a sequence of any length.
    Unbounded,
}

/// A field's full type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldType {
    /// The element type.
    pub base: BaseType,
    /// The array suffix.
    pub array: ArrayKind,
}

impl fmt::Display for FieldType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.base.fmt(f)?;
        match self.array {
            ArrayKind::Single => Ok(()),
            ArrayKind::Fixed(n) => write!(f, "[{n}]"),
            ArrayKind::Bounded(n) => write!(f, "[<={n}]"),
            ArrayKind::Unbounded => f.write_str("[]"),
        }
    }
}

/// A literal value, already checked against the type it belongs to.
#[derive(Debug, Clone, PartialEq)]
pub enum Literal {
    /// A `bool` value.
    Bool(bool),
    /// An integer value (any integer type, or a float written without a fraction).
    Int(i128),
    /// A floating-point value.
    Float(f64),
    /// A string value (unescaped).
    Str(String),
}

/// The default value of a field.
#[derive(Debug, Clone, PartialEq)]
pub enum DefaultValue {
    /// For a non-array field.
    Scalar(Literal),
    /// For an array field: the elements.
    Array(Vec<Literal>),
}

/// A constant: `TYPE NAME=value`.
#[derive(Debug, Clone, PartialEq)]
pub struct Constant {
    /// The name (UPPER_SNAKE_CASE).
    pub name: String,
    /// The type: a primitive, `string` or `wstring` (never an array or a message type).
    pub ty: BaseType,
    /// The value.
    pub value: Literal,
    /// Comment lines documenting the constant.
    pub docs: Vec<String>,
    /// Where the constant is defined.
    pub location: Location,
}

/// A field: `TYPE name [default]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    /// The name (lower_snake_case).
    pub name: String,
    /// The type.
    pub ty: FieldType,
    /// The default value, if the file gives one.
    pub default: Option<DefaultValue>,
    /// Comment lines documenting the field.
    pub docs: Vec<String>,
    /// Where the field is defined.
    pub location: Location,
}

/// One message body: a `.msg` file, or one part of a `.srv`/`.action` file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Section {
    /// The comment block at the top of the section, documenting the whole type.
    pub docs: Vec<String>,
    /// The constants, in file order.
    pub constants: Vec<Constant>,
    /// The fields, in file order.
    pub fields: Vec<Field>,
}

/// What kind of interface a file defines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum InterfaceKind {
    /// A `.msg` file: one section.
    Message,
    /// A `.srv` file: request and response sections.
    Service,
    /// An `.action` file: goal, result and feedback sections.
    Action,
}

impl InterfaceKind {
    /// The subfolder / ROS namespace: `msg`, `srv` or `action`.
    pub fn namespace(self) -> &'static str {
        match self {
            InterfaceKind::Message => "msg",
            InterfaceKind::Service => "srv",
            InterfaceKind::Action => "action",
        }
    }

    /// The file extension (without the dot).
    pub fn extension(self) -> &'static str {
        self.namespace()
    }

    /// How many sections a file of this kind has.
    pub fn section_count(self) -> usize {
        match self {
            InterfaceKind::Message => 1,
            InterfaceKind::Service => 2,
            InterfaceKind::Action => 3,
        }
    }

    /// The names ROS gives the sections (`Request`, `Goal`, ...); empty for a message.
    pub fn section_suffixes(self) -> &'static [&'static str] {
        match self {
            InterfaceKind::Message => &[""],
            InterfaceKind::Service => &["Request", "Response"],
            InterfaceKind::Action => &["Goal", "Result", "Feedback"],
        }
    }
}

/// One parsed interface file.
#[derive(Debug, Clone, PartialEq)]
pub struct Interface {
    /// The ROS package the interface belongs to.
    pub package: String,
    /// The interface name (the file stem, UpperCamelCase).
    pub name: String,
    /// Message, service or action.
    pub kind: InterfaceKind,
    /// The file it was parsed from (for error messages).
    pub file: PathBuf,
    /// The sections, as many as [`InterfaceKind::section_count`].
    pub sections: Vec<Section>,
}
