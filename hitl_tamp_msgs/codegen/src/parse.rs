//! Parser for the ROS 2 interface grammar (`.msg`, `.srv`, `.action`).
//!
//! Every line is either blank, a comment, a `---` section separator (services and actions), a
//! constant `TYPE NAME=value` or a field `TYPE name [default]`. Anything else is an error that
//! names the file, line and column; nothing is skipped. See the crate docs for the grammar.

use std::fmt;
use std::path::{Path, PathBuf};

use crate::ast::{
    ArrayKind, BaseType, Constant, DefaultValue, Field, FieldType, Interface, InterfaceKind,
    Literal, Location, PrimitiveType, Section, TypeRef,
};

/// A syntax or validity error in an interface file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseError {
    /// The file being parsed.
    pub file: PathBuf,
    /// Where the error is (1-based line and column).
    pub location: Location,
    /// What is wrong.
    pub message: String,
    /// The offending source line, for display (empty when the error is about the whole file).
    pub source_line: String,
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{}:{}: {}",
            self.file.display(),
            self.location.line,
            self.location.column,
            self.message
        )?;
        if !self.source_line.is_empty() {
            let pad = " ".repeat(self.location.column.saturating_sub(1));
            write!(f, "\n    | {}\n    | {pad}^", self.source_line)?;
        }
        Ok(())
    }
}

impl std::error::Error for ParseError {}

/// Parses an interface file, deriving the interface name from the file stem and the kind from
/// the extension (`.msg`, `.srv`, `.action`).
pub fn parse_file(path: &Path, package: &str) -> Result<Interface, crate::CodegenError> {
    let kind = match path.extension().and_then(|e| e.to_str()) {
        Some("msg") => InterfaceKind::Message,
        Some("srv") => InterfaceKind::Service,
        Some("action") => InterfaceKind::Action,
        _ => {
            return Err(crate::CodegenError::UnknownExtension {
                path: path.to_path_buf(),
            })
        }
    };
    let name = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default()
        .to_owned();
    let text = std::fs::read_to_string(path).map_err(|source| crate::CodegenError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(parse_interface(&text, path, package, &name, kind)?)
}

/// Parses the text of an interface file.
///
/// `file` is only used in error messages. `name` is the interface name (the file stem).
pub fn parse_interface(
    text: &str,
    file: &Path,
    package: &str,
    name: &str,
    kind: InterfaceKind,
) -> Result<Interface, ParseError> {
    let whole_file_error = |message: String| ParseError {
        file: file.to_path_buf(),
        location: Location { line: 1, column: 1 },
        message,
        source_line: String::new(),
    };
    if !is_package_name(package) {
        return Err(whole_file_error(format!(
            "'{package}' is not a valid package name (lower_snake_case: [a-z][a-z0-9_]*, \
             no '__', no trailing '_')"
        )));
    }
    if !is_type_name(name) {
        return Err(whole_file_error(format!(
            "'{name}' is not a valid interface name (UpperCamelCase: [A-Z][A-Za-z0-9]*); \
             rename the file"
        )));
    }

    let mut parser = SectionParser::default();
    let mut sections = Vec::new();
    let mut separators = Vec::new();
    for (index, raw_line) in text.lines().enumerate() {
        let line_no = index + 1;
        let line = raw_line.strip_suffix('\r').unwrap_or(raw_line);
        let ctx = LineCtx {
            file,
            line_no,
            line,
        };
        let (code, comment) = split_comment(line);
        let code_trimmed = code.trim();
        if code_trimmed == "---" {
            if kind == InterfaceKind::Message {
                return Err(ctx.error(
                    column_of(line, code.len() - code.trim_start().len()),
                    "'---' separates the parts of a .srv or .action file; a .msg file has only \
                     one part",
                ));
            }
            separators.push(line_no);
            sections.push(std::mem::take(&mut parser).finish());
            if let Some(c) = comment {
                parser.comment(c);
            }
            continue;
        }
        if code_trimmed.is_empty() {
            match comment {
                Some(c) => parser.comment(c),
                None => parser.blank(),
            }
            continue;
        }
        let statement = parse_statement(&ctx, code)?;
        parser.statement(&ctx, statement, comment)?;
    }
    sections.push(parser.finish());

    let expected = kind.section_count();
    if sections.len() != expected {
        let (line, message) = if sections.len() > expected {
            (
                separators[expected - 1],
                format!(
                    "a .{} file has {} part(s) separated by {} '---' line(s); this is separator \
                     number {}",
                    kind.extension(),
                    expected,
                    expected - 1,
                    expected
                ),
            )
        } else {
            (
                text.lines().count().max(1),
                format!(
                    "a .{} file needs {} '---' separator line(s) ({}), found {}",
                    kind.extension(),
                    expected - 1,
                    kind.section_suffixes().join(" / "),
                    sections.len() - 1
                ),
            )
        };
        return Err(ParseError {
            file: file.to_path_buf(),
            location: Location { line, column: 1 },
            message,
            source_line: text.lines().nth(line - 1).unwrap_or_default().to_owned(),
        });
    }

    Ok(Interface {
        package: package.to_owned(),
        name: name.to_owned(),
        kind,
        file: file.to_path_buf(),
        sections,
    })
}

/// The line being parsed, for error messages.
struct LineCtx<'a> {
    file: &'a Path,
    line_no: usize,
    line: &'a str,
}

impl LineCtx<'_> {
    fn error(&self, column: usize, message: impl Into<String>) -> ParseError {
        ParseError {
            file: self.file.to_path_buf(),
            location: Location {
                line: self.line_no,
                column,
            },
            message: message.into(),
            source_line: self.line.to_owned(),
        }
    }

    /// The 1-based column of a byte offset into the line.
    fn col(&self, byte: usize) -> usize {
        column_of(self.line, byte)
    }
}

fn column_of(line: &str, byte: usize) -> usize {
    line[..byte.min(line.len())].chars().count() + 1
}

/// Splits a line into code and comment. A `#` inside a quoted string is not a comment.
/// The comment text has its leading `#`s and one following space removed.
fn split_comment(line: &str) -> (&str, Option<String>) {
    let mut quote: Option<char> = None;
    let mut escaped = false;
    for (i, c) in line.char_indices() {
        match quote {
            Some(q) => {
                if escaped {
                    escaped = false;
                } else if c == '\\' {
                    escaped = true;
                } else if c == q {
                    quote = None;
                }
            }
            None => match c {
                '\'' | '"' => quote = Some(c),
                '#' => {
                    let text = line[i..].trim_start_matches('#');
                    let text = text.strip_prefix(' ').unwrap_or(text).trim_end();
                    return (&line[..i], Some(text.to_owned()));
                }
                _ => {}
            },
        }
    }
    (line, None)
}

/// A constant or field line, before its value is interpreted.
struct Statement {
    ty: FieldType,
    name: String,
    name_col: usize,
    kind: StatementKind,
    location: Location,
}

enum StatementKind {
    Constant { value: String, value_col: usize },
    Field { default: Option<(String, usize)> },
}

fn parse_statement(ctx: &LineCtx<'_>, code: &str) -> Result<Statement, ParseError> {
    let type_start = code.len() - code.trim_start().len();
    let rest = &code[type_start..];
    let type_len = rest.find(char::is_whitespace).unwrap_or(rest.len());
    let type_token = &rest[..type_len];
    let ty = parse_type(ctx, type_token, type_start)?;

    let after_type = type_start + type_len;
    let name_start =
        after_type + (code[after_type..].len() - code[after_type..].trim_start().len());
    if name_start >= code.trim_end().len() {
        return Err(ctx.error(
            ctx.col(after_type),
            format!("expected a field or constant name after the type '{type_token}'"),
        ));
    }
    let name_rest = &code[name_start..];
    let name_len = name_rest
        .find(|c: char| c.is_whitespace() || c == '=')
        .unwrap_or(name_rest.len());
    let name = name_rest[..name_len].to_owned();
    let after_name = name_start + name_len;
    let tail = &code[after_name..];
    let tail_trimmed = tail.trim_start();
    let tail_start = after_name + (tail.len() - tail_trimmed.len());
    let location = Location {
        line: ctx.line_no,
        column: ctx.col(type_start),
    };
    let kind = if let Some(value) = tail_trimmed.strip_prefix('=') {
        let value_trimmed = value.trim_start();
        let value_start = tail_start + 1 + (value.len() - value_trimmed.len());
        StatementKind::Constant {
            value: value_trimmed.trim_end().to_owned(),
            value_col: ctx.col(value_start),
        }
    } else if tail_trimmed.trim_end().is_empty() {
        StatementKind::Field { default: None }
    } else {
        StatementKind::Field {
            default: Some((tail_trimmed.trim_end().to_owned(), ctx.col(tail_start))),
        }
    };
    Ok(Statement {
        ty,
        name,
        name_col: ctx.col(name_start),
        kind,
        location,
    })
}

fn parse_type(ctx: &LineCtx<'_>, token: &str, start: usize) -> Result<FieldType, ParseError> {
    let (base_str, array) = match token.find('[') {
        None => (token, ArrayKind::Single),
        Some(open) => {
            let suffix = &token[open..];
            let suffix_col = ctx.col(start + open);
            let Some(inner) = suffix.strip_prefix('[').and_then(|s| s.strip_suffix(']')) else {
                return Err(ctx.error(
                    suffix_col,
                    format!("malformed array suffix '{suffix}': expected '[]', '[N]' or '[<=N]'"),
                ));
            };
            let array = if inner.is_empty() {
                ArrayKind::Unbounded
            } else if let Some(n) = inner.strip_prefix("<=") {
                ArrayKind::Bounded(parse_size(ctx, n, suffix_col + 3, "array bound")?)
            } else {
                ArrayKind::Fixed(parse_size(ctx, inner, suffix_col + 1, "array size")?)
            };
            (&token[..open], array)
        }
    };
    let base = parse_base_type(ctx, base_str, start)?;
    Ok(FieldType { base, array })
}

fn parse_size(ctx: &LineCtx<'_>, text: &str, col: usize, what: &str) -> Result<u64, ParseError> {
    if text.is_empty() || !text.bytes().all(|b| b.is_ascii_digit()) {
        return Err(ctx.error(
            col,
            format!("{what} must be a positive decimal integer, got '{text}'"),
        ));
    }
    match text.parse::<u64>() {
        Ok(0) => Err(ctx.error(col, format!("{what} must be at least 1, got 0"))),
        Ok(n) if n > u64::from(u32::MAX) => Err(ctx.error(
            col,
            format!("{what} {n} is larger than CDR's 32-bit length limit"),
        )),
        Ok(n) => Ok(n),
        Err(_) => Err(ctx.error(col, format!("{what} '{text}' is out of range"))),
    }
}

fn parse_base_type(ctx: &LineCtx<'_>, text: &str, start: usize) -> Result<BaseType, ParseError> {
    let col = ctx.col(start);
    if let Some((head, bound)) = text.split_once("<=") {
        let bound_col = col + head.chars().count() + 2;
        return match head {
            "string" => Ok(BaseType::String {
                max_bytes: Some(parse_size(ctx, bound, bound_col, "string bound")?),
            }),
            "wstring" => Ok(BaseType::WString {
                max_units: Some(parse_size(ctx, bound, bound_col, "string bound")?),
            }),
            _ => Err(ctx.error(
                col,
                format!(
                    "only 'string' and 'wstring' take an upper bound ('<=N'); '{head}' does not \
                     (for a bounded array write '{head}[<={bound}]')"
                ),
            )),
        };
    }
    match text {
        "string" => return Ok(BaseType::String { max_bytes: None }),
        "wstring" => return Ok(BaseType::WString { max_units: None }),
        "time" | "duration" => {
            let fix = if text == "time" {
                "builtin_interfaces/Time"
            } else {
                "builtin_interfaces/Duration"
            };
            return Err(ctx.error(
                col,
                format!("'{text}' is a ROS 1 built-in type; in ROS 2 write '{fix}'"),
            ));
        }
        _ => {}
    }
    if let Some(p) = PrimitiveType::from_idl_name(text) {
        return Ok(BaseType::Primitive(p));
    }
    if let Some((package, name)) = text.split_once('/') {
        if !is_package_name(package) {
            return Err(ctx.error(
                col,
                format!(
                    "'{package}' is not a valid package name in type '{text}' (lower_snake_case)"
                ),
            ));
        }
        if name.contains('/') {
            return Err(ctx.error(
                col,
                format!("type '{text}': write nested types as 'package/Type' (without 'msg/')"),
            ));
        }
        if !is_type_name(name) {
            return Err(ctx.error(
                col + package.chars().count() + 1,
                format!("'{name}' is not a valid type name in '{text}' (UpperCamelCase)"),
            ));
        }
        return Ok(BaseType::Named(TypeRef {
            package: Some(package.to_owned()),
            name: name.to_owned(),
        }));
    }
    if is_type_name(text) {
        return Ok(BaseType::Named(TypeRef {
            package: None,
            name: text.to_owned(),
        }));
    }
    let hint = match text {
        "float" | "double" => " (use float32 or float64)",
        "int" | "long" | "short" => " (use int8, int16, int32 or int64)",
        "uint" | "unsigned" => " (use uint8, uint16, uint32 or uint64)",
        "boolean" => " (use bool)",
        "octet" => " (use byte)",
        "str" => " (use string)",
        _ => "",
    };
    Err(ctx.error(
        col,
        format!(
            "unknown type '{text}': expected a primitive type, string, wstring, 'package/Type' \
             or a same-package 'Type'{hint}"
        ),
    ))
}

/// Collects the items and comments of one section.
#[derive(Default)]
struct SectionParser {
    section: Section,
    pending: Vec<String>,
    saw_item: bool,
    top_docs_taken: bool,
}

impl SectionParser {
    fn comment(&mut self, text: String) {
        self.pending.push(text);
    }

    fn blank(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        if !self.saw_item && !self.top_docs_taken {
            // A comment block at the top, followed by a blank line, documents the type.
            self.section.docs.append(&mut self.pending);
            self.top_docs_taken = true;
        } else if self.pending.last().is_some_and(|l| !l.is_empty()) {
            // A free-standing block elsewhere is kept with the next item.
            self.pending.push(String::new());
        }
    }

    fn take_docs(&mut self, trailing: Option<String>) -> Vec<String> {
        let mut docs = std::mem::take(&mut self.pending);
        while docs.last().is_some_and(|l| l.is_empty()) {
            docs.pop();
        }
        if let Some(t) = trailing {
            if !t.is_empty() {
                docs.push(t);
            }
        }
        docs
    }

    fn statement(
        &mut self,
        ctx: &LineCtx<'_>,
        st: Statement,
        trailing: Option<String>,
    ) -> Result<(), ParseError> {
        let duplicate = self.section.fields.iter().any(|f| f.name == st.name)
            || self.section.constants.iter().any(|c| c.name == st.name);
        match st.kind {
            StatementKind::Constant { value, value_col } => {
                if !is_constant_name(&st.name) {
                    return Err(ctx.error(
                        st.name_col,
                        format!(
                            "'{}' is not a valid constant name (UPPER_SNAKE_CASE: [A-Z][A-Z0-9_]*, \
                             no '__', no trailing '_')",
                            st.name
                        ),
                    ));
                }
                if duplicate {
                    return Err(ctx.error(st.name_col, format!("'{}' is defined twice", st.name)));
                }
                if st.ty.array != ArrayKind::Single {
                    return Err(ctx.error(
                        st.location.column,
                        format!("constant '{}' cannot be an array ('{}')", st.name, st.ty),
                    ));
                }
                if let BaseType::Named(t) = &st.ty.base {
                    return Err(ctx.error(
                        st.location.column,
                        format!(
                            "constant '{}' has message type '{t}'; constants must be primitives \
                             or strings",
                            st.name
                        ),
                    ));
                }
                if value.is_empty() {
                    return Err(ctx.error(
                        value_col,
                        format!("constant '{}' has no value after '='", st.name),
                    ));
                }
                let value = parse_scalar(ctx, &st.ty.base, &value, value_col)?;
                let docs = self.take_docs(trailing);
                self.saw_item = true;
                self.section.constants.push(Constant {
                    name: st.name,
                    ty: st.ty.base,
                    value,
                    docs,
                    location: st.location,
                });
            }
            StatementKind::Field { default } => {
                if !is_field_name(&st.name) {
                    let hint = if is_constant_name(&st.name) {
                        " (for a constant write 'TYPE NAME=value')"
                    } else {
                        ""
                    };
                    return Err(ctx.error(
                        st.name_col,
                        format!(
                            "'{}' is not a valid field name (lower_snake_case: [a-z][a-z0-9_]*, \
                             no '__', no trailing '_'){hint}",
                            st.name
                        ),
                    ));
                }
                if duplicate {
                    return Err(ctx.error(st.name_col, format!("'{}' is defined twice", st.name)));
                }
                let default = match default {
                    None => None,
                    Some((text, col)) => Some(parse_default(ctx, &st.ty, &text, col)?),
                };
                let docs = self.take_docs(trailing);
                self.saw_item = true;
                self.section.fields.push(Field {
                    name: st.name,
                    ty: st.ty,
                    default,
                    docs,
                    location: st.location,
                });
            }
        }
        Ok(())
    }

    fn finish(mut self) -> Section {
        let leftover = self.take_docs(None);
        if !leftover.is_empty() {
            if !self.section.docs.is_empty() {
                self.section.docs.push(String::new());
            }
            self.section.docs.extend(leftover);
        }
        self.section
    }
}

fn parse_default(
    ctx: &LineCtx<'_>,
    ty: &FieldType,
    text: &str,
    col: usize,
) -> Result<DefaultValue, ParseError> {
    if let BaseType::Named(t) = &ty.base {
        return Err(ctx.error(
            col,
            format!(
                "default values are only allowed for primitive and string fields, not for \
                 message type '{t}'"
            ),
        ));
    }
    if ty.array == ArrayKind::Single {
        return Ok(DefaultValue::Scalar(parse_scalar(
            ctx, &ty.base, text, col,
        )?));
    }
    let elements = split_array_literal(ctx, text, col)?;
    let count = elements.len() as u64;
    match ty.array {
        ArrayKind::Fixed(n) if count != n => {
            return Err(ctx.error(
                col,
                format!("'{ty}' needs exactly {n} default element(s), got {count}"),
            ))
        }
        ArrayKind::Bounded(n) if count > n => {
            return Err(ctx.error(
                col,
                format!("'{ty}' allows at most {n} element(s), the default has {count}"),
            ))
        }
        _ => {}
    }
    let mut values = Vec::with_capacity(elements.len());
    for (element, element_col) in elements {
        if matches!(ty.base, BaseType::String { .. } | BaseType::WString { .. })
            && !element.starts_with(['\'', '"'])
        {
            return Err(ctx.error(
                element_col,
                format!("string array elements must be quoted, got {element}"),
            ));
        }
        values.push(parse_scalar(ctx, &ty.base, &element, element_col)?);
    }
    Ok(DefaultValue::Array(values))
}

/// Splits `[a, b, c]` into its elements (with their columns), honouring quotes.
fn split_array_literal(
    ctx: &LineCtx<'_>,
    text: &str,
    col: usize,
) -> Result<Vec<(String, usize)>, ParseError> {
    let Some(inner) = text.strip_prefix('[').and_then(|t| t.strip_suffix(']')) else {
        return Err(ctx.error(
            col,
            format!("an array default must be written as '[a, b, ...]', got '{text}'"),
        ));
    };
    let mut elements = Vec::new();
    if inner.trim().is_empty() {
        return Ok(elements);
    }
    let mut quote: Option<char> = None;
    let mut escaped = false;
    let mut start = 0;
    let push = |from: usize, to: usize, elements: &mut Vec<(String, usize)>| {
        let raw = &inner[from..to];
        let trimmed = raw.trim_start();
        let offset = raw.len() - trimmed.len();
        let element_col = col + 1 + inner[..from + offset].chars().count();
        let element = trimmed.trim_end().to_owned();
        if element.is_empty() {
            return Err(ctx.error(element_col, "empty element in array default"));
        }
        elements.push((element, element_col));
        Ok(())
    };
    for (i, c) in inner.char_indices() {
        match quote {
            Some(q) => {
                if escaped {
                    escaped = false;
                } else if c == '\\' {
                    escaped = true;
                } else if c == q {
                    quote = None;
                }
            }
            None => match c {
                '\'' | '"' => quote = Some(c),
                ',' => {
                    push(start, i, &mut elements)?;
                    start = i + 1;
                }
                '[' | ']' => {
                    return Err(ctx.error(
                        col + 1 + inner[..i].chars().count(),
                        "nested brackets in an array default",
                    ))
                }
                _ => {}
            },
        }
    }
    if quote.is_some() {
        return Err(ctx.error(col, "unterminated string in array default"));
    }
    push(start, inner.len(), &mut elements)?;
    Ok(elements)
}

/// Parses one literal for a primitive or string type, checking its range.
fn parse_scalar(
    ctx: &LineCtx<'_>,
    base: &BaseType,
    text: &str,
    col: usize,
) -> Result<Literal, ParseError> {
    match base {
        BaseType::Primitive(PrimitiveType::Bool) => match text.to_ascii_lowercase().as_str() {
            "true" | "1" => Ok(Literal::Bool(true)),
            "false" | "0" => Ok(Literal::Bool(false)),
            _ => Err(ctx.error(
                col,
                format!("'{text}' is not a bool value (true, false, 1 or 0)"),
            )),
        },
        BaseType::Primitive(p) if p.is_float() => {
            let value = if let Some(i) = parse_integer(text) {
                i as f64
            } else {
                let looks_numeric = text
                    .bytes()
                    .all(|b| b.is_ascii_digit() || matches!(b, b'.' | b'e' | b'E' | b'+' | b'-'));
                match text.parse::<f64>() {
                    Ok(v) if looks_numeric && v.is_finite() => v,
                    _ => {
                        return Err(ctx.error(
                            col,
                            format!(
                                "'{text}' is not a finite {} value (e.g. 1.5, -2, 3e-4)",
                                p.idl_name()
                            ),
                        ))
                    }
                }
            };
            if *p == PrimitiveType::Float32 && value.abs() > f64::from(f32::MAX) {
                return Err(ctx.error(col, format!("{text} is out of range for float32")));
            }
            Ok(Literal::Float(value))
        }
        BaseType::Primitive(p) => {
            let (min, max) = p.integer_range().unwrap_or((0, 0));
            match parse_integer(text) {
                Some(v) if (min..=max).contains(&v) => Ok(Literal::Int(v)),
                Some(_) => Err(ctx.error(
                    col,
                    format!(
                        "{text} is out of range for {} ({min}..={max})",
                        p.idl_name()
                    ),
                )),
                None => Err(ctx.error(
                    col,
                    format!(
                        "'{text}' is not an integer literal for {} (decimal, or 0x/0o/0b \
                         prefixed)",
                        p.idl_name()
                    ),
                )),
            }
        }
        BaseType::String { max_bytes } => {
            let s = parse_string_literal(ctx, text, col)?;
            if let Some(n) = max_bytes {
                if s.len() as u64 > *n {
                    return Err(ctx.error(
                        col,
                        format!(
                            "string value is {} bytes long, more than the bound {n}",
                            s.len()
                        ),
                    ));
                }
            }
            Ok(Literal::Str(s))
        }
        BaseType::WString { max_units } => {
            let s = parse_string_literal(ctx, text, col)?;
            if let Some(n) = max_units {
                let units = s.encode_utf16().count() as u64;
                if units > *n {
                    return Err(ctx.error(
                        col,
                        format!(
                            "wstring value is {units} UTF-16 units long, more than the bound {n}"
                        ),
                    ));
                }
            }
            Ok(Literal::Str(s))
        }
        BaseType::Named(t) => Err(ctx.error(col, format!("type '{t}' cannot have a value"))),
    }
}

fn parse_integer(text: &str) -> Option<i128> {
    let (negative, digits) = match text.as_bytes().first()? {
        b'-' => (true, &text[1..]),
        b'+' => (false, &text[1..]),
        _ => (false, text),
    };
    let (radix, digits) = if let Some(d) = digits
        .strip_prefix("0x")
        .or_else(|| digits.strip_prefix("0X"))
    {
        (16, d)
    } else if let Some(d) = digits.strip_prefix("0o") {
        (8, d)
    } else if let Some(d) = digits.strip_prefix("0b") {
        (2, d)
    } else {
        (10, digits)
    };
    if digits.is_empty() || !digits.chars().all(|c| c.is_digit(radix)) {
        return None;
    }
    let magnitude = i128::from_str_radix(digits, radix).ok()?;
    Some(if negative { -magnitude } else { magnitude })
}

/// A quoted string (`'...'` or `"..."`, with `\\`, `\'`, `\"`, `\n`, `\t` escapes) or, when
/// unquoted, the text as written.
fn parse_string_literal(ctx: &LineCtx<'_>, text: &str, col: usize) -> Result<String, ParseError> {
    let Some(quote) = text.chars().next().filter(|c| *c == '\'' || *c == '"') else {
        return Ok(text.to_owned());
    };
    let mut out = String::new();
    let mut chars = text.char_indices().skip(1);
    while let Some((i, c)) = chars.next() {
        if c == quote {
            let rest = &text[i + c.len_utf8()..];
            if !rest.trim().is_empty() {
                return Err(ctx.error(
                    col + text[..i].chars().count() + 1,
                    format!("unexpected text after the closing quote: '{}'", rest.trim()),
                ));
            }
            return Ok(out);
        }
        if c == '\\' {
            match chars.next() {
                Some((_, 'n')) => out.push('\n'),
                Some((_, 't')) => out.push('\t'),
                Some((_, e @ ('\\' | '\'' | '"'))) => out.push(e),
                Some((j, e)) => {
                    return Err(ctx.error(
                        col + text[..j].chars().count() - 1,
                        format!("unknown escape '\\{e}' in string literal"),
                    ))
                }
                None => break,
            }
        } else {
            out.push(c);
        }
    }
    Err(ctx.error(col, format!("unterminated string literal {text}")))
}

fn is_snake(name: &str, lower: bool) -> bool {
    let mut chars = name.chars();
    let first_ok = chars.next().is_some_and(|c| {
        if lower {
            c.is_ascii_lowercase()
        } else {
            c.is_ascii_uppercase()
        }
    });
    first_ok
        && name.chars().all(|c| {
            c == '_'
                || c.is_ascii_digit()
                || if lower {
                    c.is_ascii_lowercase()
                } else {
                    c.is_ascii_uppercase()
                }
        })
        && !name.contains("__")
        && !name.ends_with('_')
}

/// Whether `name` is a valid ROS package name (`[a-z][a-z0-9_]*`, no `__`, no trailing `_`).
pub fn is_package_name(name: &str) -> bool {
    is_snake(name, true)
}

/// Whether `name` is a valid field name (same rules as package names).
pub fn is_field_name(name: &str) -> bool {
    is_snake(name, true)
}

/// Whether `name` is a valid constant name (`[A-Z][A-Z0-9_]*`, no `__`, no trailing `_`).
pub fn is_constant_name(name: &str) -> bool {
    is_snake(name, false)
}

/// Whether `name` is a valid type name (`[A-Z][A-Za-z0-9]*`).
pub fn is_type_name(name: &str) -> bool {
    let mut chars = name.chars();
    chars.next().is_some_and(|c| c.is_ascii_uppercase()) && chars.all(|c| c.is_ascii_alphanumeric())
}
