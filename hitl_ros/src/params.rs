//! Node parameters: declarations (type, default, units, valid range, description), values from
//! `-p name:=value` and `--params-file`, and validation.
//!
//! Every parameter a node reads is declared up front with a [`ParamDecl`], the way moveit_servo
//! declares its parameters: the declarations drive `--help`, the checks of every value a user
//! gives (unknown names, wrong types, values out of range are errors, never silently ignored),
//! and the declaration of the parameters on the ROS node.
//!
//! Value syntax is YAML, as in rcl: `-p rate_hz:=20.0`, `-p names:="[a, b]"`, `-p frame:=base`.
//! An integer is accepted where a double is declared (`-p rate_hz:=20`); nothing else is
//! converted (quote a number to pass it as a string: `-p id:="'42'"`). Booleans are `true` and
//! `false` (also `True`/`TRUE`); `yes`/`on` are strings, as in YAML 1.2.

use std::{collections::BTreeMap, fmt, path::PathBuf};

use thiserror::Error;
use yaml_rust2::{Yaml, YamlLoader};

/// The type of a parameter (the types of `rcl_interfaces/msg/ParameterType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ParamType {
    /// `bool`.
    Bool,
    /// `integer` (i64).
    Integer,
    /// `double` (f64).
    Double,
    /// `string`.
    String,
    /// `byte_array`.
    ByteArray,
    /// `bool_array`.
    BoolArray,
    /// `integer_array`.
    IntegerArray,
    /// `double_array`.
    DoubleArray,
    /// `string_array`.
    StringArray,
}

impl ParamType {
    /// Whether the type is one of the array types.
    pub fn is_array(self) -> bool {
        matches!(
            self,
            Self::ByteArray
                | Self::BoolArray
                | Self::IntegerArray
                | Self::DoubleArray
                | Self::StringArray
        )
    }
}

impl fmt::Display for ParamType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Bool => "bool",
            Self::Integer => "integer",
            Self::Double => "double",
            Self::String => "string",
            Self::ByteArray => "byte_array",
            Self::BoolArray => "bool_array",
            Self::IntegerArray => "integer_array",
            Self::DoubleArray => "double_array",
            Self::StringArray => "string_array",
        })
    }
}

/// A parameter value.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    /// A boolean.
    Bool(bool),
    /// A 64-bit integer.
    Integer(i64),
    /// A double.
    Double(f64),
    /// A string.
    String(String),
    /// Bytes.
    ByteArray(Vec<u8>),
    /// Booleans.
    BoolArray(Vec<bool>),
    /// Integers.
    IntegerArray(Vec<i64>),
    /// Doubles.
    DoubleArray(Vec<f64>),
    /// Strings.
    StringArray(Vec<String>),
}

impl ParamValue {
    /// The value's type.
    pub fn param_type(&self) -> ParamType {
        match self {
            Self::Bool(_) => ParamType::Bool,
            Self::Integer(_) => ParamType::Integer,
            Self::Double(_) => ParamType::Double,
            Self::String(_) => ParamType::String,
            Self::ByteArray(_) => ParamType::ByteArray,
            Self::BoolArray(_) => ParamType::BoolArray,
            Self::IntegerArray(_) => ParamType::IntegerArray,
            Self::DoubleArray(_) => ParamType::DoubleArray,
            Self::StringArray(_) => ParamType::StringArray,
        }
    }

    fn array_len(&self) -> Option<usize> {
        match self {
            Self::ByteArray(v) => Some(v.len()),
            Self::BoolArray(v) => Some(v.len()),
            Self::IntegerArray(v) => Some(v.len()),
            Self::DoubleArray(v) => Some(v.len()),
            Self::StringArray(v) => Some(v.len()),
            _ => None,
        }
    }

    /// Parses a value written in YAML, as in `-p name:=VALUE`.
    pub fn parse_yaml(text: &str) -> Result<Self, String> {
        let docs = YamlLoader::load_from_str(text).map_err(|e| format!("not valid YAML: {e}"))?;
        match docs.as_slice() {
            [] => Err("no value given (for an empty string write '')".to_owned()),
            [doc] => Self::from_yaml(doc),
            _ => Err("more than one YAML document".to_owned()),
        }
    }

    /// Converts a parsed YAML node into a value: scalars and homogeneous sequences of scalars.
    pub fn from_yaml(yaml: &Yaml) -> Result<Self, String> {
        match yaml {
            Yaml::Boolean(b) => Ok(Self::Bool(*b)),
            Yaml::Integer(i) => Ok(Self::Integer(*i)),
            Yaml::Real(text) => yaml
                .as_f64()
                .map(Self::Double)
                .ok_or_else(|| format!("`{text}` is not a number")),
            Yaml::String(s) => Ok(Self::String(s.clone())),
            Yaml::Null => Err("no value given (null; for an empty string write '')".to_owned()),
            Yaml::Hash(_) => Err("a mapping is not a parameter value (nested parameters are written as `a.b:=value`)".to_owned()),
            Yaml::Alias(_) => Err("YAML aliases are not supported".to_owned()),
            Yaml::BadValue => Err("not a valid YAML value".to_owned()),
            Yaml::Array(items) => Self::from_yaml_sequence(items),
        }
    }

    fn from_yaml_sequence(items: &[Yaml]) -> Result<Self, String> {
        if items.is_empty() {
            // Typeless: coerced to the declared array type by `coerce`.
            return Ok(Self::StringArray(Vec::new()));
        }
        let scalars: Vec<ParamValue> = items
            .iter()
            .map(Self::from_yaml)
            .collect::<Result<_, _>>()?;
        let all = |t: ParamType| scalars.iter().all(|v| v.param_type() == t);
        if all(ParamType::Bool) {
            Ok(Self::BoolArray(
                scalars.iter().filter_map(|v| v.as_bool()).collect(),
            ))
        } else if all(ParamType::Integer) {
            Ok(Self::IntegerArray(
                scalars.iter().filter_map(|v| v.as_i64()).collect(),
            ))
        } else if scalars
            .iter()
            .all(|v| matches!(v.param_type(), ParamType::Integer | ParamType::Double))
        {
            Ok(Self::DoubleArray(
                scalars.iter().filter_map(|v| v.as_f64()).collect(),
            ))
        } else if all(ParamType::String) {
            Ok(Self::StringArray(
                scalars
                    .iter()
                    .filter_map(|v| v.as_str().map(str::to_owned))
                    .collect(),
            ))
        } else if scalars.iter().any(|v| v.param_type().is_array()) {
            Err("nested sequences are not parameter values".to_owned())
        } else {
            Err(
                "a sequence must hold items of one type (all bool, all numbers or all strings)"
                    .to_owned(),
            )
        }
    }

    /// The value as a bool, if it is one.
    pub fn as_bool(&self) -> Option<bool> {
        match self {
            Self::Bool(b) => Some(*b),
            _ => None,
        }
    }

    /// The value as an integer, if it is one.
    pub fn as_i64(&self) -> Option<i64> {
        match self {
            Self::Integer(i) => Some(*i),
            _ => None,
        }
    }

    /// The value as a double; integers convert.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Self::Double(d) => Some(*d),
            // Exact for |i| < 2^53, which covers every value a user types.
            #[allow(clippy::cast_precision_loss)] // reason: see the line above
            Self::Integer(i) => Some(*i as f64),
            _ => None,
        }
    }

    /// The value as a string, if it is one.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Self::String(s) => Some(s),
            _ => None,
        }
    }

    /// Converts the value to `target` where that is lossless and unsurprising: same type,
    /// integer → double, integer array → double array, integers in 0..=255 → byte array, and an
    /// empty sequence to any array type.
    pub fn coerce(self, target: ParamType) -> Result<Self, Self> {
        if self.param_type() == target {
            return Ok(self);
        }
        if target.is_array() && self.array_len() == Some(0) {
            return Ok(match target {
                ParamType::ByteArray => Self::ByteArray(Vec::new()),
                ParamType::BoolArray => Self::BoolArray(Vec::new()),
                ParamType::IntegerArray => Self::IntegerArray(Vec::new()),
                ParamType::DoubleArray => Self::DoubleArray(Vec::new()),
                _ => Self::StringArray(Vec::new()),
            });
        }
        match (self, target) {
            (Self::Integer(i), ParamType::Double) => {
                #[allow(clippy::cast_precision_loss)] // reason: exact for |i| < 2^53
                Ok(Self::Double(i as f64))
            }
            (Self::IntegerArray(v), ParamType::DoubleArray) => {
                #[allow(clippy::cast_precision_loss)] // reason: exact for |i| < 2^53
                Ok(Self::DoubleArray(v.into_iter().map(|i| i as f64).collect()))
            }
            (Self::IntegerArray(v), ParamType::ByteArray) => {
                match v
                    .iter()
                    .map(|i| u8::try_from(*i))
                    .collect::<Result<Vec<u8>, _>>()
                {
                    Ok(bytes) => Ok(Self::ByteArray(bytes)),
                    Err(_) => Err(Self::IntegerArray(v)),
                }
            }
            (other, _) => Err(other),
        }
    }
}

fn fmt_f64(f: &mut fmt::Formatter<'_>, d: f64) -> fmt::Result {
    // Always show a decimal point so a double reads as a double (`1.0`, not `1`).
    if d.is_finite() && d.fract() == 0.0 && d.abs() < 1e15 {
        write!(f, "{d:.1}")
    } else {
        write!(f, "{d}")
    }
}

fn fmt_list<T>(
    f: &mut fmt::Formatter<'_>,
    items: &[T],
    each: impl Fn(&mut fmt::Formatter<'_>, &T) -> fmt::Result,
) -> fmt::Result {
    f.write_str("[")?;
    for (i, item) in items.iter().enumerate() {
        if i > 0 {
            f.write_str(", ")?;
        }
        each(f, item)?;
    }
    f.write_str("]")
}

impl fmt::Display for ParamValue {
    /// Writes the value in the YAML syntax `-p` accepts.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Bool(b) => write!(f, "{b}"),
            Self::Integer(i) => write!(f, "{i}"),
            Self::Double(d) => fmt_f64(f, *d),
            Self::String(s) => write!(f, "'{}'", s.replace('\'', "''")),
            Self::ByteArray(v) => fmt_list(f, v, |f, b| write!(f, "{b}")),
            Self::BoolArray(v) => fmt_list(f, v, |f, b| write!(f, "{b}")),
            Self::IntegerArray(v) => fmt_list(f, v, |f, i| write!(f, "{i}")),
            Self::DoubleArray(v) => fmt_list(f, v, |f, d| fmt_f64(f, *d)),
            Self::StringArray(v) => fmt_list(f, v, |f, s| write!(f, "'{}'", s.replace('\'', "''"))),
        }
    }
}

/// The valid values of a parameter. For array parameters it applies to every element.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamRange {
    /// Integers in `from..=to`; with `step > 0` only `from + k·step`
    /// (as `rcl_interfaces/msg/IntegerRange`).
    Integer {
        /// Smallest valid value.
        from: i64,
        /// Largest valid value.
        to: i64,
        /// Step between valid values; 0 means any integer in the range.
        step: u64,
    },
    /// Doubles in `from..=to` (as `rcl_interfaces/msg/FloatingPointRange` with step 0).
    /// Non-finite values are always rejected by a range.
    Double {
        /// Smallest valid value.
        from: f64,
        /// Largest valid value.
        to: f64,
    },
    /// One of the listed strings.
    OneOf(Vec<String>),
}

impl ParamRange {
    fn admits_i64(&self, i: i64) -> bool {
        match self {
            Self::Integer { from, to, step } => {
                (*from..=*to).contains(&i)
                    && (*step == 0 || (i128::from(i) - i128::from(*from)) % i128::from(*step) == 0)
            }
            #[allow(clippy::cast_precision_loss)] // reason: exact for |i| < 2^53
            Self::Double { .. } => self.admits_f64(i as f64),
            Self::OneOf(_) => true,
        }
    }

    fn admits_f64(&self, d: f64) -> bool {
        match self {
            Self::Double { from, to } => d.is_finite() && *from <= d && d <= *to,
            Self::Integer { .. } | Self::OneOf(_) => true,
        }
    }

    fn admits_str(&self, s: &str) -> bool {
        match self {
            Self::OneOf(choices) => choices.iter().any(|c| c == s),
            _ => true,
        }
    }

    /// Whether `value` (each element, for arrays) lies in the range.
    pub fn admits(&self, value: &ParamValue) -> bool {
        match value {
            ParamValue::Bool(_) | ParamValue::BoolArray(_) => true,
            ParamValue::Integer(i) => self.admits_i64(*i),
            ParamValue::Double(d) => self.admits_f64(*d),
            ParamValue::String(s) => self.admits_str(s),
            ParamValue::ByteArray(v) => v.iter().all(|b| self.admits_i64(i64::from(*b))),
            ParamValue::IntegerArray(v) => v.iter().all(|i| self.admits_i64(*i)),
            ParamValue::DoubleArray(v) => v.iter().all(|d| self.admits_f64(*d)),
            ParamValue::StringArray(v) => v.iter().all(|s| self.admits_str(s)),
        }
    }
}

impl fmt::Display for ParamRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Integer { from, to, step } if *step > 1 => {
                write!(f, "[{from}, {to}] in steps of {step}")
            }
            Self::Integer {
                from, to: i64::MAX, ..
            } => write!(f, ">= {from}"),
            Self::Integer { from, to, .. } => write!(f, "[{from}, {to}]"),
            Self::Double { from, to } => {
                f.write_str("[")?;
                fmt_f64(f, *from)?;
                f.write_str(", ")?;
                fmt_f64(f, *to)?;
                f.write_str("]")
            }
            Self::OneOf(choices) => write!(f, "one of {}", choices.join(", ")),
        }
    }
}

/// What the value of a string (or each element of a string-array) parameter must be, beyond
/// its type: names, topics and paths are checked when the node starts (and on every set), so
/// a value that cannot work is refused with the parameter's name instead of failing later.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StringFormat {
    /// A ROS name token (`[A-Za-z_][A-Za-z0-9_]*`, as a node name or a namespace token), e.g.
    /// a robot name that becomes part of topic names and paths.
    Name,
    /// [`StringFormat::Name`] or "" (the parameter's "derive it" value).
    NameOrEmpty,
    /// A topic name as a node writes it: relative (`objects/estimated`), absolute or private
    /// (`~/x`), tokens of letters, digits and `_`.
    Topic,
    /// A path of an existing directory.
    ExistingDir,
    /// [`StringFormat::ExistingDir`] or "" (none).
    ExistingDirOrEmpty,
}

impl StringFormat {
    /// Why `value` does not have this format, or `None`.
    pub fn problem(self, value: &str) -> Option<String> {
        match self {
            Self::NameOrEmpty | Self::ExistingDirOrEmpty if value.is_empty() => None,
            Self::Name | Self::NameOrEmpty => crate::names::validate_node_name(value)
                .err()
                .map(|e| e.to_string().replacen("node name", "name", 1)),
            Self::Topic => crate::names::expand(value, "node", "/")
                .err()
                .map(|e| e.to_string()),
            Self::ExistingDir | Self::ExistingDirOrEmpty => {
                let path = std::path::Path::new(value);
                match std::fs::metadata(path) {
                    Ok(m) if m.is_dir() => None,
                    Ok(_) => Some(format!("{value} is not a directory")),
                    Err(e) => Some(format!("directory {value}: {e}")),
                }
            }
        }
    }
}

impl fmt::Display for StringFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Name => "a name: letters, digits and `_`, not starting with a digit",
            Self::NameOrEmpty => {
                "\"\" or a name: letters, digits and `_`, not starting with a digit"
            }
            Self::Topic => {
                "a topic name: `/`-separated tokens of letters, digits and `_`, e.g. objects/estimated"
            }
            Self::ExistingDir => "an existing directory",
            Self::ExistingDirOrEmpty => "\"\" or an existing directory",
        })
    }
}

/// The declaration of one parameter: name, type, default, units, valid range, description.
///
/// ```
/// use hitl_ros::params::ParamDecl;
/// let rate = ParamDecl::double("rate_hz", 20.0)
///     .units("Hz")
///     .range_f64(0.1, 1000.0)
///     .describe("Publishing rate.");
/// assert_eq!(rate.name(), "rate_hz");
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct ParamDecl {
    name: String,
    param_type: ParamType,
    default: Option<ParamValue>,
    units: Option<String>,
    range: Option<ParamRange>,
    length: Option<usize>,
    format: Option<StringFormat>,
    description: String,
    read_only: bool,
}

impl ParamDecl {
    /// A parameter of type `param_type` that has no default: the user must set it.
    pub fn required(name: &str, param_type: ParamType) -> Self {
        Self {
            name: name.to_owned(),
            param_type,
            default: None,
            units: None,
            range: None,
            length: None,
            format: None,
            description: String::new(),
            read_only: false,
        }
    }

    fn with_default(name: &str, default: ParamValue) -> Self {
        let mut decl = Self::required(name, default.param_type());
        decl.default = Some(default);
        decl
    }

    /// A `bool` parameter.
    pub fn bool(name: &str, default: bool) -> Self {
        Self::with_default(name, ParamValue::Bool(default))
    }

    /// An `integer` parameter.
    pub fn integer(name: &str, default: i64) -> Self {
        Self::with_default(name, ParamValue::Integer(default))
    }

    /// A `double` parameter.
    pub fn double(name: &str, default: f64) -> Self {
        Self::with_default(name, ParamValue::Double(default))
    }

    /// A `string` parameter.
    pub fn string(name: &str, default: &str) -> Self {
        Self::with_default(name, ParamValue::String(default.to_owned()))
    }

    /// A `double_array` parameter.
    pub fn double_array(name: &str, default: &[f64]) -> Self {
        Self::with_default(name, ParamValue::DoubleArray(default.to_vec()))
    }

    /// An `integer_array` parameter.
    pub fn integer_array(name: &str, default: &[i64]) -> Self {
        Self::with_default(name, ParamValue::IntegerArray(default.to_vec()))
    }

    /// A `string_array` parameter.
    pub fn string_array(name: &str, default: &[&str]) -> Self {
        Self::with_default(
            name,
            ParamValue::StringArray(default.iter().map(|s| (*s).to_owned()).collect()),
        )
    }

    /// A `bool_array` parameter.
    pub fn bool_array(name: &str, default: &[bool]) -> Self {
        Self::with_default(name, ParamValue::BoolArray(default.to_vec()))
    }

    /// Sets the default value (its type must be the declared type, see [`Self::check`]).
    #[must_use]
    pub fn default_value(mut self, value: ParamValue) -> Self {
        self.default = Some(value);
        self
    }

    /// Sets the units, shown by `--help` (SI: `m`, `rad`, `s`, `Hz`, `m/s`).
    #[must_use]
    pub fn units(mut self, units: &str) -> Self {
        self.units = Some(units.to_owned());
        self
    }

    /// Restricts an integer (array) parameter to `from..=to`.
    #[must_use]
    pub fn range_i64(mut self, from: i64, to: i64) -> Self {
        self.range = Some(ParamRange::Integer { from, to, step: 0 });
        self
    }

    /// Restricts an integer (array) parameter to `from, from + step, …, ≤ to`.
    #[must_use]
    pub fn range_i64_step(mut self, from: i64, to: i64, step: u64) -> Self {
        self.range = Some(ParamRange::Integer { from, to, step });
        self
    }

    /// Restricts a double (array) parameter to the finite values in `from..=to`.
    #[must_use]
    pub fn range_f64(mut self, from: f64, to: f64) -> Self {
        self.range = Some(ParamRange::Double { from, to });
        self
    }

    /// Restricts a string (array) parameter to the listed choices.
    #[must_use]
    pub fn one_of(mut self, choices: &[&str]) -> Self {
        self.range = Some(ParamRange::OneOf(
            choices.iter().map(|c| (*c).to_owned()).collect(),
        ));
        self
    }

    /// Requires a string (array) parameter's values to have `format` (checked at start-up).
    #[must_use]
    pub fn format(mut self, format: StringFormat) -> Self {
        self.format = Some(format);
        self
    }

    /// The required format of a string (array) parameter.
    pub fn string_format(&self) -> Option<StringFormat> {
        self.format
    }

    /// Requires an array parameter to have exactly `len` elements.
    #[must_use]
    pub fn length(mut self, len: usize) -> Self {
        self.length = Some(len);
        self
    }

    /// Sets the one-line description shown by `--help`.
    #[must_use]
    pub fn describe(mut self, description: &str) -> Self {
        self.description = description.to_owned();
        self
    }

    /// Marks the parameter read-only: it can be set at start-up only, not changed while the
    /// node runs.
    #[must_use]
    pub fn read_only(mut self) -> Self {
        self.read_only = true;
        self
    }

    /// The parameter's name (`.`-separated tokens, e.g. `qos.depth`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The declared type.
    pub fn param_type(&self) -> ParamType {
        self.param_type
    }

    /// The default, if any.
    pub fn default(&self) -> Option<&ParamValue> {
        self.default.as_ref()
    }

    /// The units, if any.
    pub fn units_str(&self) -> Option<&str> {
        self.units.as_deref()
    }

    /// The valid range, if any.
    pub fn range(&self) -> Option<&ParamRange> {
        self.range.as_ref()
    }

    /// The required array length, if any.
    pub fn required_len(&self) -> Option<usize> {
        self.length
    }

    /// The description.
    pub fn description(&self) -> &str {
        &self.description
    }

    /// Whether the parameter can only be set at start-up.
    pub fn is_read_only(&self) -> bool {
        self.read_only
    }

    /// Checks the declaration itself: a valid name, a default of the declared type within the
    /// range, a range that fits the type.
    pub fn check(&self) -> Result<(), ParamError> {
        let bad = |reason: String| ParamError::BadDeclaration {
            name: self.name.clone(),
            reason,
        };
        if self.name.is_empty()
            || self.name.split('.').any(|t| {
                t.is_empty()
                    || t.starts_with(|c: char| c.is_ascii_digit())
                    || !t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            })
        {
            return Err(bad(
                "a name is `.`-separated tokens of letters, digits and `_`".into(),
            ));
        }
        if let Some(range) = &self.range {
            let fits = match (range, self.param_type) {
                (
                    ParamRange::Integer { from, to, .. },
                    ParamType::Integer | ParamType::IntegerArray | ParamType::ByteArray,
                ) => from <= to,
                (ParamRange::Double { from, to }, ParamType::Double | ParamType::DoubleArray) => {
                    from <= to
                }
                (ParamRange::OneOf(c), ParamType::String | ParamType::StringArray) => !c.is_empty(),
                _ => false,
            };
            if !fits {
                return Err(bad(format!(
                    "the range {range} does not fit a {}",
                    self.param_type
                )));
            }
        }
        if self.format.is_some()
            && !matches!(self.param_type, ParamType::String | ParamType::StringArray)
        {
            return Err(bad("a format applies to string parameters only".into()));
        }
        if self.length.is_some() && !self.param_type.is_array() {
            return Err(bad("a length applies to array parameters only".into()));
        }
        if let Some(default) = &self.default {
            if default.param_type() != self.param_type {
                return Err(bad(format!(
                    "the default {default} is a {}, not a {}",
                    default.param_type(),
                    self.param_type
                )));
            }
            self.validate(default.clone(), &ParamOrigin::Default)
                .map_err(|e| bad(format!("the default is invalid: {e}")))?;
        }
        Ok(())
    }

    /// Converts and checks a value given for this parameter.
    pub fn validate(
        &self,
        value: ParamValue,
        origin: &ParamOrigin,
    ) -> Result<ParamValue, ParamError> {
        let value = value
            .coerce(self.param_type)
            .map_err(|v| ParamError::TypeMismatch {
                name: self.name.clone(),
                expected: self.param_type,
                got: v.param_type(),
                value: v.to_string(),
                origin: origin.clone(),
            })?;
        if let Some(range) = &self.range {
            if !range.admits(&value) {
                return Err(ParamError::OutOfRange {
                    name: self.name.clone(),
                    value: value.to_string(),
                    range: range.to_string(),
                    units: self.units.clone().unwrap_or_default(),
                    origin: origin.clone(),
                });
            }
        }
        if let Some(format) = self.format {
            let strings: Vec<&str> = match &value {
                ParamValue::String(s) => vec![s.as_str()],
                ParamValue::StringArray(v) => v.iter().map(String::as_str).collect(),
                _ => Vec::new(),
            };
            // A default that names a directory is checked when it is used, not when declared.
            let checked = !matches!(origin, ParamOrigin::Default)
                || !matches!(
                    format,
                    StringFormat::ExistingDir | StringFormat::ExistingDirOrEmpty
                );
            for s in strings.into_iter().filter(|_| checked) {
                if let Some(reason) = format.problem(s) {
                    return Err(ParamError::BadFormat {
                        name: self.name.clone(),
                        value: s.to_owned(),
                        reason: format!("{reason}; expected {format}"),
                        origin: origin.clone(),
                    });
                }
            }
        }
        if let (Some(len), Some(got)) = (self.length, value.array_len()) {
            if len != got {
                return Err(ParamError::WrongLength {
                    name: self.name.clone(),
                    expected: len,
                    got,
                    origin: origin.clone(),
                });
            }
        }
        Ok(value)
    }

    /// One `--help` line: name, type, default, units, range and description.
    pub fn help_line(&self) -> String {
        let mut line = format!("  {} ({})", self.name, self.param_type);
        match &self.default {
            Some(d) => line.push_str(&format!(", default {d}")),
            None => line.push_str(", required"),
        }
        if let Some(u) = &self.units {
            line.push_str(&format!(", units {u}"));
        }
        if let Some(r) = &self.range {
            line.push_str(&format!(", valid {r}"));
        }
        if let Some(l) = self.length {
            line.push_str(&format!(", {l} elements"));
        }
        if let Some(f) = self.format {
            line.push_str(&format!(", {f}"));
        }
        if self.read_only {
            line.push_str(", read-only");
        }
        if !self.description.is_empty() {
            line.push_str(&format!("\n      {}", self.description));
        }
        line
    }
}

/// The standard parameters every node has: `use_sim_time` (as in every ROS 2 node).
pub fn standard_params() -> Vec<ParamDecl> {
    vec![ParamDecl::bool("use_sim_time", false)
        .describe("Use the /clock topic instead of the system clock for ROS time.")]
}

/// Where a parameter value came from (for error messages).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ParamOrigin {
    /// The declaration's default.
    Default,
    /// `-p name:=value` on the command line.
    CommandLine,
    /// A `--params-file`.
    File(PathBuf),
    /// A parameter set while the node runs (the ROS parameter services).
    Runtime,
}

impl fmt::Display for ParamOrigin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Default => f.write_str("the default"),
            Self::CommandLine => f.write_str("-p on the command line"),
            Self::File(p) => write!(f, "params file {}", p.display()),
            Self::Runtime => f.write_str("a parameter set request"),
        }
    }
}

/// What is wrong with a parameter.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ParamError {
    /// A value was given for a parameter the node does not declare.
    #[error("unknown parameter `{name}` for node {node} (from {origin}); this node's parameters are: {known}. Run with --help for their types and ranges")]
    Unknown {
        /// The unknown name.
        name: String,
        /// The node's fully qualified name.
        node: String,
        /// Where it came from.
        origin: ParamOrigin,
        /// The declared names, comma-separated.
        known: String,
    },
    /// A value of the wrong type.
    #[error("parameter `{name}` has type {expected}, but {origin} gives the {got} value {value}")]
    TypeMismatch {
        /// The parameter.
        name: String,
        /// The declared type.
        expected: ParamType,
        /// The given value's type.
        got: ParamType,
        /// The given value.
        value: String,
        /// Where it came from.
        origin: ParamOrigin,
    },
    /// A value outside the declared range.
    #[error(
        "parameter `{name}` = {value} (from {origin}) is out of range: valid is {range}{}",
        units_suffix(units)
    )]
    OutOfRange {
        /// The parameter.
        name: String,
        /// The given value.
        value: String,
        /// The valid range.
        range: String,
        /// The parameter's units (may be empty).
        units: String,
        /// Where it came from.
        origin: ParamOrigin,
    },
    /// A string that is not a valid name, topic or path for the parameter.
    #[error("parameter `{name}` = {value:?} (from {origin}) is invalid: {reason}")]
    BadFormat {
        /// The parameter.
        name: String,
        /// The given value (the offending element, for arrays).
        value: String,
        /// What is wrong with it and what the parameter takes.
        reason: String,
        /// Where it came from.
        origin: ParamOrigin,
    },
    /// An array of the wrong length.
    #[error("parameter `{name}` needs {expected} elements, but {origin} gives {got}")]
    WrongLength {
        /// The parameter.
        name: String,
        /// The declared length.
        expected: usize,
        /// The given length.
        got: usize,
        /// Where it came from.
        origin: ParamOrigin,
    },
    /// A value that is not valid YAML or not a parameter value.
    #[error("parameter `{name}` (from {origin}): {reason}")]
    Malformed {
        /// The parameter.
        name: String,
        /// Where it came from.
        origin: ParamOrigin,
        /// What is wrong.
        reason: String,
    },
    /// A required parameter was not set.
    #[error("parameter `{name}` ({param_type}) is required: set it with -p {name}:=VALUE or in a --params-file")]
    Missing {
        /// The parameter.
        name: String,
        /// Its type.
        param_type: ParamType,
    },
    /// A params file that cannot be read or is not a ROS 2 params file.
    #[error("params file {path}: {reason}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A read-only parameter set while the node runs.
    #[error("parameter `{name}` is read-only: set it at start-up with -p or --params-file")]
    ReadOnly {
        /// The parameter.
        name: String,
    },
    /// A parameter declared twice or with an invalid declaration (a bug in the node).
    #[error("invalid declaration of parameter `{name}`: {reason}")]
    BadDeclaration {
        /// The parameter.
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// The node read a parameter as a type other than the declared one (a bug in the node).
    #[error("parameter `{name}` is declared as {declared} but was read as {requested}")]
    WrongAccess {
        /// The parameter.
        name: String,
        /// The declared type (or "undeclared").
        declared: String,
        /// The type asked for.
        requested: ParamType,
    },
}

fn units_suffix(units: &str) -> String {
    if units.is_empty() {
        String::new()
    } else {
        format!(" {units}")
    }
}

/// One section of a params file: the node-name pattern and its parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamsFileSection {
    /// The node pattern, normalised to start with `/` (e.g. `/robot_0/sim_robot`, `/**`).
    pub node_pattern: String,
    /// The parameters, with nested keys joined by `.`.
    pub params: Vec<(String, ParamValue)>,
}

impl ParamsFileSection {
    /// Whether the pattern contains a wildcard (`*` or `**`).
    pub fn is_wildcard(&self) -> bool {
        self.node_pattern.contains('*')
    }
}

/// Whether a params-file node pattern matches a node's fully qualified name. Tokens are
/// matched one to one; `*` matches one token and `**` any number of tokens (also none), as in
/// rcl: `/**` matches every node, `/**/sim_robot` every `sim_robot`.
pub fn node_pattern_matches(pattern: &str, node_fqn: &str) -> bool {
    fn tokens(s: &str) -> Vec<&str> {
        s.split('/').filter(|t| !t.is_empty()).collect()
    }
    fn matches(p: &[&str], n: &[&str]) -> bool {
        match p.split_first() {
            None => n.is_empty(),
            Some((&"**", rest)) => (0..=n.len()).any(|skip| matches(rest, &n[skip..])),
            Some((first, rest)) => match n.split_first() {
                Some((name, n_rest)) => (*first == "*" || first == name) && matches(rest, n_rest),
                None => false,
            },
        }
    }
    matches(&tokens(pattern), &tokens(node_fqn))
}

fn yaml_key(key: &Yaml) -> Option<String> {
    match key {
        Yaml::String(s) => Some(s.clone()),
        Yaml::Integer(i) => Some(i.to_string()),
        Yaml::Boolean(b) => Some(b.to_string()),
        _ => None,
    }
}

fn flatten(
    prefix: &str,
    yaml: &Yaml,
    out: &mut Vec<(String, ParamValue)>,
    err: &dyn Fn(String) -> ParamError,
) -> Result<(), ParamError> {
    let Yaml::Hash(map) = yaml else {
        return Err(err(format!(
            "`ros__parameters` of `{prefix}` must be a mapping"
        )));
    };
    for (key, value) in map {
        let key = yaml_key(key)
            .ok_or_else(|| err(format!("a parameter name must be text, in `{prefix}`")))?;
        let name = if prefix.is_empty() {
            key
        } else {
            format!("{prefix}.{key}")
        };
        if let Yaml::Hash(_) = value {
            flatten(&name, value, out, err)?;
        } else {
            let v = ParamValue::from_yaml(value)
                .map_err(|reason| err(format!("parameter `{name}`: {reason}")))?;
            out.push((name, v));
        }
    }
    Ok(())
}

fn collect_sections(
    path: &mut Vec<String>,
    yaml: &Yaml,
    out: &mut Vec<ParamsFileSection>,
    err: &dyn Fn(String) -> ParamError,
) -> Result<(), ParamError> {
    let Yaml::Hash(map) = yaml else {
        return Err(err(format!(
            "expected a mapping under `{}` (node name, then `ros__parameters:`)",
            path.join("/")
        )));
    };
    for (key, value) in map {
        let key = yaml_key(key).ok_or_else(|| err("node names must be text".to_owned()))?;
        if key == "ros__parameters" {
            if path.is_empty() {
                return Err(err(
                    "`ros__parameters` must be under a node name (e.g. `/**:` or `my_node:`)"
                        .to_owned(),
                ));
            }
            let joined = path.join("/");
            let pattern = format!(
                "/{}",
                joined
                    .split('/')
                    .filter(|t| !t.is_empty())
                    .collect::<Vec<_>>()
                    .join("/")
            );
            let mut params = Vec::new();
            flatten("", value, &mut params, err)?;
            out.push(ParamsFileSection {
                node_pattern: pattern,
                params,
            });
        } else {
            path.push(key);
            collect_sections(path, value, out, err)?;
            path.pop();
        }
    }
    Ok(())
}

/// Parses the text of a ROS 2 params file:
///
/// ```yaml
/// /**:                  # every node
///   ros__parameters:
///     use_sim_time: true
/// robot_0:              # namespace, nested or written as /robot_0/sim_robot
///   sim_robot:
///     ros__parameters:
///       rate_hz: 20.0
///       qos:            # nested keys become qos.depth
///         depth: 10
/// ```
pub fn parse_params_file(
    text: &str,
    path: &std::path::Path,
) -> Result<Vec<ParamsFileSection>, ParamError> {
    let err = |reason: String| ParamError::File {
        path: path.to_owned(),
        reason,
    };
    let docs = YamlLoader::load_from_str(text).map_err(|e| err(format!("not valid YAML: {e}")))?;
    let mut sections = Vec::new();
    for doc in &docs {
        if matches!(doc, Yaml::Null) {
            continue;
        }
        collect_sections(&mut Vec::new(), doc, &mut sections, &err)?;
    }
    Ok(sections)
}

/// A node's parameter values, checked against its declarations.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    decls: Vec<ParamDecl>,
    values: BTreeMap<String, ParamValue>,
}

/// One value to apply, in command-line order (see [`Params::resolve`]).
#[derive(Debug, Clone, PartialEq)]
pub enum ParamAssignment {
    /// `-p name:=value` (already parsed).
    Inline {
        /// Parameter name.
        name: String,
        /// The value as written (YAML).
        value: String,
    },
    /// `--params-file path`, already read.
    File {
        /// The file's path.
        path: PathBuf,
        /// Its sections.
        sections: Vec<ParamsFileSection>,
    },
}

impl Params {
    /// Checks declarations (each valid, no name twice) and returns the defaults.
    pub fn from_decls(decls: Vec<ParamDecl>) -> Result<Self, ParamError> {
        let mut values = BTreeMap::new();
        for (i, decl) in decls.iter().enumerate() {
            decl.check()?;
            if decls[..i].iter().any(|d| d.name == decl.name) {
                return Err(ParamError::BadDeclaration {
                    name: decl.name.clone(),
                    reason: "declared twice".to_owned(),
                });
            }
            if let Some(d) = &decl.default {
                values.insert(decl.name.clone(), d.clone());
            }
        }
        Ok(Self { decls, values })
    }

    /// Applies assignments in order (the last one wins, as in rcl) for the node `node_fqn`,
    /// then checks that every required parameter is set.
    ///
    /// Unknown names are errors, except in params-file sections with a wildcard node pattern
    /// (`/**`): those are shared by many nodes, so a name this node does not declare is
    /// meant for another node and is skipped.
    pub fn resolve(
        decls: Vec<ParamDecl>,
        assignments: &[ParamAssignment],
        node_fqn: &str,
    ) -> Result<Self, ParamError> {
        let mut params = Self::from_decls(decls)?;
        for assignment in assignments {
            match assignment {
                ParamAssignment::Inline { name, value } => {
                    let origin = ParamOrigin::CommandLine;
                    let parsed =
                        ParamValue::parse_yaml(value).map_err(|reason| ParamError::Malformed {
                            name: name.clone(),
                            origin: origin.clone(),
                            reason,
                        })?;
                    params.apply(name, parsed, &origin, node_fqn, true)?;
                }
                ParamAssignment::File { path, sections } => {
                    let origin = ParamOrigin::File(path.clone());
                    for section in sections
                        .iter()
                        .filter(|s| node_pattern_matches(&s.node_pattern, node_fqn))
                    {
                        for (name, value) in &section.params {
                            params.apply(
                                name,
                                value.clone(),
                                &origin,
                                node_fqn,
                                !section.is_wildcard(),
                            )?;
                        }
                    }
                }
            }
        }
        if let Some(missing) = params
            .decls
            .iter()
            .find(|d| !params.values.contains_key(&d.name))
        {
            return Err(ParamError::Missing {
                name: missing.name.clone(),
                param_type: missing.param_type,
            });
        }
        Ok(params)
    }

    fn apply(
        &mut self,
        name: &str,
        value: ParamValue,
        origin: &ParamOrigin,
        node_fqn: &str,
        strict: bool,
    ) -> Result<(), ParamError> {
        let Some(decl) = self.decls.iter().find(|d| d.name == name) else {
            if strict {
                return Err(ParamError::Unknown {
                    name: name.to_owned(),
                    node: node_fqn.to_owned(),
                    origin: origin.clone(),
                    known: self
                        .decls
                        .iter()
                        .map(|d| d.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
            log::debug!("{origin}: parameter `{name}` is not declared by {node_fqn}; skipped (wildcard section)");
            return Ok(());
        };
        let value = decl.validate(value, origin)?;
        self.values.insert(name.to_owned(), value);
        Ok(())
    }

    /// Sets a parameter while the node runs (from a parameter service request): the value must
    /// pass the same checks, and read-only parameters cannot change.
    pub fn set(&mut self, name: &str, value: ParamValue) -> Result<(), ParamError> {
        let value = self.check_set(name, value)?;
        self.values.insert(name.to_owned(), value);
        Ok(())
    }

    /// The checks of [`Self::set`] without storing: the converted value, or why it is refused.
    pub fn check_set(&self, name: &str, value: ParamValue) -> Result<ParamValue, ParamError> {
        let Some(decl) = self.decl(name) else {
            return Err(ParamError::Unknown {
                name: name.to_owned(),
                node: String::from("this node"),
                origin: ParamOrigin::Runtime,
                known: self
                    .decls
                    .iter()
                    .map(|d| d.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        };
        if decl.read_only {
            return Err(ParamError::ReadOnly {
                name: name.to_owned(),
            });
        }
        decl.validate(value, &ParamOrigin::Runtime)
    }

    /// The declarations.
    pub fn decls(&self) -> &[ParamDecl] {
        &self.decls
    }

    /// The declaration of `name`, if declared.
    pub fn decl(&self, name: &str) -> Option<&ParamDecl> {
        self.decls.iter().find(|d| d.name == name)
    }

    /// The value of `name`, if declared and set.
    pub fn get(&self, name: &str) -> Option<&ParamValue> {
        self.values.get(name)
    }

    /// All values, by name.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &ParamValue)> {
        self.values.iter().map(|(k, v)| (k.as_str(), v))
    }

    fn typed<'a, T>(
        &'a self,
        name: &str,
        requested: ParamType,
        get: impl Fn(&'a ParamValue) -> Option<T>,
    ) -> Result<T, ParamError> {
        let wrong = || ParamError::WrongAccess {
            name: name.to_owned(),
            declared: self
                .decl(name)
                .map_or_else(|| "undeclared".to_owned(), |d| d.param_type.to_string()),
            requested,
        };
        match self.decl(name) {
            Some(d) if d.param_type == requested => {
                self.values.get(name).and_then(get).ok_or_else(wrong)
            }
            _ => Err(wrong()),
        }
    }

    /// The `bool` parameter `name`.
    pub fn bool(&self, name: &str) -> Result<bool, ParamError> {
        self.typed(name, ParamType::Bool, ParamValue::as_bool)
    }

    /// The `integer` parameter `name`.
    pub fn i64(&self, name: &str) -> Result<i64, ParamError> {
        self.typed(name, ParamType::Integer, ParamValue::as_i64)
    }

    /// The `double` parameter `name`.
    pub fn f64(&self, name: &str) -> Result<f64, ParamError> {
        self.typed(name, ParamType::Double, ParamValue::as_f64)
    }

    /// The `string` parameter `name`.
    pub fn str(&self, name: &str) -> Result<&str, ParamError> {
        self.typed(name, ParamType::String, ParamValue::as_str)
    }

    /// The `double_array` parameter `name`.
    pub fn f64_array(&self, name: &str) -> Result<&[f64], ParamError> {
        self.typed(name, ParamType::DoubleArray, |v| match v {
            ParamValue::DoubleArray(a) => Some(a.as_slice()),
            _ => None,
        })
    }

    /// The `integer_array` parameter `name`.
    pub fn i64_array(&self, name: &str) -> Result<&[i64], ParamError> {
        self.typed(name, ParamType::IntegerArray, |v| match v {
            ParamValue::IntegerArray(a) => Some(a.as_slice()),
            _ => None,
        })
    }

    /// The `string_array` parameter `name`.
    pub fn str_array(&self, name: &str) -> Result<&[String], ParamError> {
        self.typed(name, ParamType::StringArray, |v| match v {
            ParamValue::StringArray(a) => Some(a.as_slice()),
            _ => None,
        })
    }

    /// The `bool_array` parameter `name`.
    pub fn bool_array(&self, name: &str) -> Result<&[bool], ParamError> {
        self.typed(name, ParamType::BoolArray, |v| match v {
            ParamValue::BoolArray(a) => Some(a.as_slice()),
            _ => None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decls() -> Vec<ParamDecl> {
        let mut d = standard_params();
        d.extend([
            ParamDecl::double("rate_hz", 20.0)
                .units("Hz")
                .range_f64(0.1, 1000.0)
                .describe("Rate."),
            ParamDecl::integer("count", 0).range_i64(0, 1_000_000),
            ParamDecl::string("qos_reliability", "reliable").one_of(&["reliable", "best_effort"]),
            ParamDecl::double_array("home_rad", &[0.0; 3])
                .length(3)
                .range_f64(-3.0, 3.0),
            ParamDecl::integer("qos.depth", 10).range_i64_step(1, 100, 1),
        ]);
        d
    }

    fn inline(name: &str, value: &str) -> ParamAssignment {
        ParamAssignment::Inline {
            name: name.into(),
            value: value.into(),
        }
    }

    /// Issue 15: names, topics and directories are refused at start-up with the parameter's
    /// name, the value and what it takes.
    #[test]
    fn names_topics_and_directories_are_checked_with_the_parameter_named() {
        let tmp = std::env::temp_dir();
        let d = vec![
            ParamDecl::string("robot_name", "").format(StringFormat::NameOrEmpty),
            ParamDecl::string("objects_topic", "objects/estimated").format(StringFormat::Topic),
            ParamDecl::string("constraints_dir", "").format(StringFormat::ExistingDirOrEmpty),
            ParamDecl::string("task", "square").one_of(&["square", "coffee"]),
        ];
        let ok = Params::resolve(
            d.clone(),
            &[
                inline("robot_name", "robot_0"),
                inline("objects_topic", "/robot_0/objects/estimated"),
                inline("constraints_dir", tmp.to_str().unwrap()),
            ],
            "/n",
        );
        assert!(ok.is_ok(), "{ok:?}");
        assert!(
            Params::resolve(d.clone(), &[], "/n").is_ok(),
            "the defaults"
        );
        for (name, value, want) in [
            ("robot_name", "'robot 0'", "' '"),
            ("robot_name", "0robot", "digit"),
            ("objects_topic", "'bad topic!'", "' '"),
            ("objects_topic", "a//b", "empty token"),
            ("constraints_dir", "/nonexistent", "No such file"),
            ("task", "nosuch", "one of square, coffee"),
        ] {
            let e = Params::resolve(d.clone(), &[inline(name, value)], "/n")
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("parameter `{name}`")), "{e}");
            assert!(e.contains(want), "{e}");
        }
        let e = Params::resolve(d, &[inline("robot_name", "'a b'")], "/n").unwrap_err();
        assert!(e.to_string().contains("expected \"\" or a name"), "{e}");
        assert!(ParamDecl::integer("x", 1)
            .format(StringFormat::Name)
            .check()
            .is_err());
    }

    #[test]
    fn defaults_without_assignments() {
        let p = Params::resolve(decls(), &[], "/n").unwrap();
        assert_eq!(p.f64("rate_hz").unwrap(), 20.0);
        assert!(!p.bool("use_sim_time").unwrap());
        assert_eq!(p.str("qos_reliability").unwrap(), "reliable");
        assert_eq!(p.i64("qos.depth").unwrap(), 10);
    }

    #[test]
    fn inline_values_parse_as_yaml_and_last_wins() {
        let p = Params::resolve(
            decls(),
            &[
                inline("rate_hz", "5"),
                inline("rate_hz", "50.5"),
                inline("use_sim_time", "true"),
                inline("home_rad", "[0.1, -1, 2.5]"),
                inline("qos_reliability", "best_effort"),
            ],
            "/n",
        )
        .unwrap();
        assert_eq!(p.f64("rate_hz").unwrap(), 50.5);
        assert!(p.bool("use_sim_time").unwrap());
        assert_eq!(p.f64_array("home_rad").unwrap(), &[0.1, -1.0, 2.5]);
        assert_eq!(p.str("qos_reliability").unwrap(), "best_effort");
    }

    #[test]
    fn integer_is_accepted_for_double() {
        let p = Params::resolve(decls(), &[inline("rate_hz", "10")], "/n").unwrap();
        assert_eq!(p.f64("rate_hz").unwrap(), 10.0);
    }

    #[test]
    fn errors_name_the_parameter_and_the_fix() {
        let e = Params::resolve(decls(), &[inline("rate_hzz", "1.0")], "/r/n").unwrap_err();
        assert!(matches!(e, ParamError::Unknown { .. }));
        let msg = e.to_string();
        assert!(
            msg.contains("rate_hzz") && msg.contains("/r/n") && msg.contains("rate_hz,"),
            "{msg}"
        );

        let e = Params::resolve(decls(), &[inline("rate_hz", "fast")], "/n").unwrap_err();
        assert!(
            matches!(
                e,
                ParamError::TypeMismatch {
                    expected: ParamType::Double,
                    got: ParamType::String,
                    ..
                }
            ),
            "{e}"
        );

        let e = Params::resolve(decls(), &[inline("count", "1.5")], "/n").unwrap_err();
        assert!(matches!(e, ParamError::TypeMismatch { .. }), "{e}");

        let e = Params::resolve(decls(), &[inline("rate_hz", "0.0")], "/n").unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, ParamError::OutOfRange { .. }));
        assert!(msg.contains("[0.1, 1000.0]") && msg.contains("Hz"), "{msg}");

        let e = Params::resolve(decls(), &[inline("rate_hz", ".nan")], "/n").unwrap_err();
        assert!(matches!(e, ParamError::OutOfRange { .. }), "{e}");

        let e =
            Params::resolve(decls(), &[inline("qos_reliability", "sometimes")], "/n").unwrap_err();
        assert!(
            e.to_string().contains("one of reliable, best_effort"),
            "{e}"
        );

        let e = Params::resolve(decls(), &[inline("home_rad", "[1.0, 2.0]")], "/n").unwrap_err();
        assert!(
            matches!(
                e,
                ParamError::WrongLength {
                    expected: 3,
                    got: 2,
                    ..
                }
            ),
            "{e}"
        );

        let e =
            Params::resolve(decls(), &[inline("home_rad", "[1.0, 2.0, 9.0]")], "/n").unwrap_err();
        assert!(matches!(e, ParamError::OutOfRange { .. }), "{e}");

        let e = Params::resolve(decls(), &[inline("rate_hz", "")], "/n").unwrap_err();
        assert!(matches!(e, ParamError::Malformed { .. }), "{e}");

        let e = Params::resolve(decls(), &[inline("rate_hz", "[1, 'a']")], "/n").unwrap_err();
        assert!(matches!(e, ParamError::Malformed { .. }), "{e}");

        let e = Params::resolve(decls(), &[inline("rate_hz", "{a: 1}")], "/n").unwrap_err();
        assert!(matches!(e, ParamError::Malformed { .. }), "{e}");

        let e = Params::resolve(decls(), &[inline("qos.depth", "0")], "/n").unwrap_err();
        assert!(matches!(e, ParamError::OutOfRange { .. }), "{e}");
    }

    #[test]
    fn required_parameters_must_be_set() {
        let d = vec![ParamDecl::required("urdf_path", ParamType::String)];
        let e = Params::resolve(d.clone(), &[], "/n").unwrap_err();
        assert!(matches!(e, ParamError::Missing { .. }));
        assert!(e.to_string().contains("-p urdf_path:="), "{e}");
        let p = Params::resolve(d, &[inline("urdf_path", "/tmp/panda.urdf")], "/n").unwrap();
        assert_eq!(p.str("urdf_path").unwrap(), "/tmp/panda.urdf");
    }

    #[test]
    fn quoted_numbers_are_strings() {
        let d = vec![ParamDecl::string("id", "")];
        let p = Params::resolve(d.clone(), &[inline("id", "'42'")], "/n").unwrap();
        assert_eq!(p.str("id").unwrap(), "42");
        assert!(Params::resolve(d, &[inline("id", "42")], "/n").is_err());
    }

    #[test]
    fn empty_sequences_take_the_declared_type() {
        let d = vec![
            ParamDecl::double_array("a", &[1.0]),
            ParamDecl::string_array("s", &["x"]),
        ];
        let p = Params::resolve(d, &[inline("a", "[]"), inline("s", "[]")], "/n").unwrap();
        assert!(p.f64_array("a").unwrap().is_empty());
        assert!(p.str_array("s").unwrap().is_empty());
    }

    #[test]
    fn bad_declarations_are_caught() {
        assert!(Params::from_decls(vec![ParamDecl::integer("x", 5).range_i64(0, 3)]).is_err());
        assert!(
            Params::from_decls(vec![ParamDecl::integer("x", 1), ParamDecl::integer("x", 2)])
                .is_err()
        );
        assert!(Params::from_decls(vec![ParamDecl::integer("x", 1).range_f64(0.0, 1.0)]).is_err());
        assert!(Params::from_decls(vec![ParamDecl::integer("bad-name", 1)]).is_err());
        assert!(Params::from_decls(vec![ParamDecl::integer("x", 1).length(2)]).is_err());
        assert!(Params::from_decls(vec![
            ParamDecl::integer("x", 1).default_value(ParamValue::Bool(true))
        ])
        .is_err());
    }

    #[test]
    fn wrong_access_is_an_error_not_a_panic() {
        let p = Params::resolve(decls(), &[], "/n").unwrap();
        assert!(matches!(
            p.i64("rate_hz"),
            Err(ParamError::WrongAccess { .. })
        ));
        assert!(matches!(p.f64("nope"), Err(ParamError::WrongAccess { .. })));
    }

    #[test]
    fn runtime_set_checks_range_and_read_only() {
        let mut d = decls();
        d.push(ParamDecl::string("frame", "base").read_only());
        let mut p = Params::resolve(d, &[], "/n").unwrap();
        p.set("rate_hz", ParamValue::Double(30.0)).unwrap();
        assert_eq!(p.f64("rate_hz").unwrap(), 30.0);
        assert!(matches!(
            p.set("rate_hz", ParamValue::Double(-1.0)),
            Err(ParamError::OutOfRange { .. })
        ));
        assert!(matches!(
            p.set("frame", ParamValue::String("x".into())),
            Err(ParamError::ReadOnly { .. })
        ));
        assert!(matches!(
            p.set("zzz", ParamValue::Bool(true)),
            Err(ParamError::Unknown { .. })
        ));
    }

    #[test]
    fn node_patterns() {
        assert!(node_pattern_matches("/**", "/n"));
        assert!(node_pattern_matches("/**", "/a/b/n"));
        assert!(node_pattern_matches("/n", "/n"));
        assert!(!node_pattern_matches("/n", "/r/n"));
        assert!(node_pattern_matches("/r/n", "/r/n"));
        assert!(node_pattern_matches("/*/n", "/r/n"));
        assert!(!node_pattern_matches("/*/n", "/n"));
        assert!(node_pattern_matches("/**/n", "/n"));
        assert!(node_pattern_matches("/**/n", "/a/b/n"));
        assert!(!node_pattern_matches("/**/n", "/a/b/m"));
        assert!(node_pattern_matches("/r/*", "/r/n"));
    }

    const FILE: &str = r"
/**:
  ros__parameters:
    use_sim_time: true
    some_other_nodes_param: 3
robot_0:
  sim:
    ros__parameters:
      rate_hz: 40
      qos:
        depth: 20
/robot_1/sim:
  ros__parameters:
    rate_hz: 60.0
";

    #[test]
    fn params_file_sections() {
        let s = parse_params_file(FILE, std::path::Path::new("p.yaml")).unwrap();
        let patterns: Vec<&str> = s.iter().map(|s| s.node_pattern.as_str()).collect();
        assert_eq!(patterns, ["/**", "/robot_0/sim", "/robot_1/sim"]);
        assert_eq!(
            s[1].params,
            vec![
                ("rate_hz".into(), ParamValue::Integer(40)),
                ("qos.depth".into(), ParamValue::Integer(20))
            ]
        );
    }

    #[test]
    fn params_file_applies_to_matching_nodes_and_skips_wildcard_unknowns() {
        let sections = parse_params_file(FILE, std::path::Path::new("p.yaml")).unwrap();
        let file = ParamAssignment::File {
            path: "p.yaml".into(),
            sections,
        };
        let p0 = Params::resolve(decls(), std::slice::from_ref(&file), "/robot_0/sim").unwrap();
        assert!(p0.bool("use_sim_time").unwrap());
        assert_eq!(p0.f64("rate_hz").unwrap(), 40.0);
        assert_eq!(p0.i64("qos.depth").unwrap(), 20);
        let p1 = Params::resolve(decls(), std::slice::from_ref(&file), "/robot_1/sim").unwrap();
        assert_eq!(p1.f64("rate_hz").unwrap(), 60.0);
        assert_eq!(p1.i64("qos.depth").unwrap(), 10);
        // Command line after the file wins.
        let p = Params::resolve(
            decls(),
            &[file.clone(), inline("rate_hz", "1.5")],
            "/robot_1/sim",
        )
        .unwrap();
        assert_eq!(p.f64("rate_hz").unwrap(), 1.5);
        // File after the command line wins.
        let p =
            Params::resolve(decls(), &[inline("rate_hz", "1.5"), file], "/robot_1/sim").unwrap();
        assert_eq!(p.f64("rate_hz").unwrap(), 60.0);
    }

    #[test]
    fn params_file_unknown_in_named_section_is_an_error() {
        let text = "sim:\n  ros__parameters:\n    rate_hzz: 1.0\n";
        let sections = parse_params_file(text, std::path::Path::new("p.yaml")).unwrap();
        let e = Params::resolve(
            decls(),
            &[ParamAssignment::File {
                path: "p.yaml".into(),
                sections,
            }],
            "/sim",
        )
        .unwrap_err();
        assert!(matches!(e, ParamError::Unknown { .. }));
        assert!(e.to_string().contains("p.yaml"), "{e}");
    }

    #[test]
    fn malformed_params_files() {
        let p = std::path::Path::new("p.yaml");
        assert!(parse_params_file("ros__parameters:\n  a: 1\n", p).is_err());
        assert!(parse_params_file("node: 3\n", p).is_err());
        assert!(parse_params_file("node:\n  ros__parameters: 3\n", p).is_err());
        assert!(parse_params_file("node:\n  ros__parameters:\n    a: [1, [2]]\n", p).is_err());
        assert!(parse_params_file("node: [unclosed\n", p).is_err());
        assert!(parse_params_file("", p).unwrap().is_empty());
    }

    #[test]
    fn display_round_trips_through_yaml() {
        for v in [
            ParamValue::Double(1.0),
            ParamValue::Double(-0.25),
            ParamValue::Integer(7),
            ParamValue::Bool(true),
            ParamValue::String("it's".into()),
            ParamValue::DoubleArray(vec![1.0, 2.5]),
            ParamValue::StringArray(vec!["a".into(), "b c".into()]),
        ] {
            assert_eq!(ParamValue::parse_yaml(&v.to_string()).unwrap(), v, "{v}");
        }
    }

    #[test]
    fn help_lines_show_type_default_units_range() {
        let line = ParamDecl::double("rate_hz", 20.0)
            .units("Hz")
            .range_f64(0.1, 1000.0)
            .describe("Rate.")
            .help_line();
        assert!(
            line.contains("rate_hz (double), default 20.0, units Hz, valid [0.1, 1000.0]"),
            "{line}"
        );
        assert!(line.contains("Rate."));
    }
}
