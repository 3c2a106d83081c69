//! Parser tests: every construct of the grammar, and every kind of bad line with the exact
//! file, line, column and message it must be reported with.

use hitl_idl_codegen::ast::{
    ArrayKind, BaseType, DefaultValue, FieldType, Interface, InterfaceKind, Literal, Location,
    PrimitiveType, TypeRef,
};
use hitl_idl_codegen::{parse_interface, ParseError};

fn msg(text: &str) -> Interface {
    parse_interface(
        text,
        "msg/T.msg".as_ref(),
        "pkg",
        "T",
        InterfaceKind::Message,
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

fn msg_err(text: &str) -> ParseError {
    match parse_interface(
        text,
        "msg/T.msg".as_ref(),
        "pkg",
        "T",
        InterfaceKind::Message,
    ) {
        Ok(i) => panic!("expected an error, parsed {i:?}"),
        Err(e) => e,
    }
}

/// Asserts the error is at `line:column` and its message contains `needle`.
fn assert_err(text: &str, line: usize, column: usize, needle: &str) {
    let e = msg_err(text);
    assert_eq!(
        e.location,
        Location { line, column },
        "location of {:?} (message: {})",
        text,
        e.message
    );
    assert!(
        e.message.contains(needle),
        "message {:?} should contain {:?}",
        e.message,
        needle
    );
}

fn ty(base: BaseType, array: ArrayKind) -> FieldType {
    FieldType { base, array }
}

fn prim(p: PrimitiveType) -> BaseType {
    BaseType::Primitive(p)
}

#[test]
fn every_primitive_type_parses() {
    let text: String = PrimitiveType::ALL
        .iter()
        .map(|p| format!("{} f_{}\n", p.idl_name(), p.idl_name()))
        .collect();
    let m = msg(&text);
    let fields = &m.sections[0].fields;
    assert_eq!(fields.len(), 13);
    for (f, p) in fields.iter().zip(PrimitiveType::ALL) {
        assert_eq!(f.ty, ty(prim(p), ArrayKind::Single));
        assert_eq!(f.name, format!("f_{}", p.idl_name()));
    }
}

#[test]
fn strings_arrays_and_nested_types() {
    let m = msg("string a\n\
         wstring b\n\
         string<=10 c\n\
         wstring<=3 d\n\
         int32[] e\n\
         float64[3] f\n\
         uint8[<=16] g\n\
         string<=5[<=2] h\n\
         geometry_msgs/Pose i\n\
         Other[] j\n\
         std_msgs/Header[4] k\n");
    let f: Vec<&FieldType> = m.sections[0].fields.iter().map(|f| &f.ty).collect();
    assert_eq!(
        *f[0],
        ty(BaseType::String { max_bytes: None }, ArrayKind::Single)
    );
    assert_eq!(
        *f[1],
        ty(BaseType::WString { max_units: None }, ArrayKind::Single)
    );
    assert_eq!(
        *f[2],
        ty(
            BaseType::String {
                max_bytes: Some(10)
            },
            ArrayKind::Single
        )
    );
    assert_eq!(
        *f[3],
        ty(BaseType::WString { max_units: Some(3) }, ArrayKind::Single)
    );
    assert_eq!(*f[4], ty(prim(PrimitiveType::Int32), ArrayKind::Unbounded));
    assert_eq!(*f[5], ty(prim(PrimitiveType::Float64), ArrayKind::Fixed(3)));
    assert_eq!(
        *f[6],
        ty(prim(PrimitiveType::UInt8), ArrayKind::Bounded(16))
    );
    assert_eq!(
        *f[7],
        ty(
            BaseType::String { max_bytes: Some(5) },
            ArrayKind::Bounded(2)
        )
    );
    assert_eq!(
        *f[8],
        ty(
            BaseType::Named(TypeRef {
                package: Some("geometry_msgs".into()),
                name: "Pose".into()
            }),
            ArrayKind::Single
        )
    );
    assert_eq!(
        *f[9],
        ty(
            BaseType::Named(TypeRef {
                package: None,
                name: "Other".into()
            }),
            ArrayKind::Unbounded
        )
    );
    assert_eq!(f[10].array, ArrayKind::Fixed(4));
    // Display round-trips the IDL spelling.
    assert_eq!(f[7].to_string(), "string<=5[<=2]");
    assert_eq!(f[10].to_string(), "std_msgs/Header[4]");
}

#[test]
fn constants_of_every_kind() {
    let m = msg("int32 A=-5\n\
         uint8 B = 0xff\n\
         int64 C=0b101\n\
         uint16 D=0o17\n\
         float64 E=1.5e3\n\
         float32 F=2\n\
         bool G=true\n\
         bool H=0\n\
         string I='it\\'s'\n\
         string J=\"hash # inside\"  # a real comment\n\
         string K=plain words\n\
         wstring L=\"wide\"\n\
         char M=65\n\
         byte N=255\n");
    let c = &m.sections[0].constants;
    let values: Vec<&Literal> = c.iter().map(|c| &c.value).collect();
    assert_eq!(*values[0], Literal::Int(-5));
    assert_eq!(*values[1], Literal::Int(255));
    assert_eq!(*values[2], Literal::Int(5));
    assert_eq!(*values[3], Literal::Int(15));
    assert_eq!(*values[4], Literal::Float(1500.0));
    assert_eq!(*values[5], Literal::Float(2.0));
    assert_eq!(*values[6], Literal::Bool(true));
    assert_eq!(*values[7], Literal::Bool(false));
    assert_eq!(c[8].value, Literal::Str("it's".into()));
    assert_eq!(c[9].value, Literal::Str("hash # inside".into()));
    assert_eq!(c[9].docs, vec!["a real comment".to_owned()]);
    assert_eq!(c[10].value, Literal::Str("plain words".into()));
    assert_eq!(c[11].ty, BaseType::WString { max_units: None });
    assert_eq!(c[12].value, Literal::Int(65));
    assert_eq!(c[13].value, Literal::Int(255));
    assert!(m.sections[0].fields.is_empty());
}

#[test]
fn quoted_string_with_doubled_quote_is_an_error_not_a_guess() {
    // 'it''s' is not a valid literal in this grammar (no doubling); the text after the first
    // closing quote is reported.
    let e = parse_interface(
        "string I='it''s'\n",
        "msg/T.msg".as_ref(),
        "pkg",
        "T",
        InterfaceKind::Message,
    )
    .unwrap_err();
    assert!(
        e.message
            .contains("unexpected text after the closing quote"),
        "{}",
        e.message
    );
}

#[test]
fn default_values() {
    let m = msg("int32 a 5\n\
         float32 b -0.25\n\
         float64 c 3\n\
         bool d True\n\
         string e \"hi \\\"there\\\"\\n\"\n\
         string f unquoted text\n\
         string<=3 g 'abc'\n\
         int16[] h [1, -2, 3]\n\
         float64[3] i [0.5, 1, 2e-3]\n\
         string[<=2] j ['a,b', \"c\"]\n\
         bool[2] k [true, false]\n\
         uint8[] l []\n");
    let d: Vec<&DefaultValue> = m.sections[0]
        .fields
        .iter()
        .map(|f| f.default.as_ref().expect("default"))
        .collect();
    assert_eq!(*d[0], DefaultValue::Scalar(Literal::Int(5)));
    assert_eq!(*d[1], DefaultValue::Scalar(Literal::Float(-0.25)));
    assert_eq!(*d[2], DefaultValue::Scalar(Literal::Float(3.0)));
    assert_eq!(*d[3], DefaultValue::Scalar(Literal::Bool(true)));
    assert_eq!(
        *d[4],
        DefaultValue::Scalar(Literal::Str("hi \"there\"\n".into()))
    );
    assert_eq!(
        *d[5],
        DefaultValue::Scalar(Literal::Str("unquoted text".into()))
    );
    assert_eq!(*d[6], DefaultValue::Scalar(Literal::Str("abc".into())));
    assert_eq!(
        *d[7],
        DefaultValue::Array(vec![Literal::Int(1), Literal::Int(-2), Literal::Int(3)])
    );
    assert_eq!(
        *d[8],
        DefaultValue::Array(vec![
            Literal::Float(0.5),
            Literal::Float(1.0),
            Literal::Float(0.002)
        ])
    );
    assert_eq!(
        *d[9],
        DefaultValue::Array(vec![Literal::Str("a,b".into()), Literal::Str("c".into())])
    );
    assert_eq!(
        *d[10],
        DefaultValue::Array(vec![Literal::Bool(true), Literal::Bool(false)])
    );
    assert_eq!(*d[11], DefaultValue::Array(vec![]));
}

#[test]
fn comments_document_the_type_and_the_items() {
    let m = msg("# Type doc line 1.\n\
         #  indented line 2\n\
         \n\
         # Doc of a.\n\
         int32 a  # trailing of a\n\
         \n\
         # Free block.\n\
         \n\
         # Doc of B.\n\
         uint8 B=1\n\
         int32 c\n\
         # leftover at the end\n");
    let s = &m.sections[0];
    assert_eq!(s.docs[0], "Type doc line 1.");
    assert_eq!(s.docs[1], " indented line 2");
    assert_eq!(s.fields[0].docs, vec!["Doc of a.", "trailing of a"]);
    assert_eq!(s.constants[0].docs, vec!["Free block.", "", "Doc of B."]);
    assert!(s.fields[1].docs.is_empty());
    assert_eq!(
        s.docs.last().map(String::as_str),
        Some("leftover at the end")
    );
}

#[test]
fn a_comment_directly_above_the_first_field_documents_the_field() {
    let m = msg("# Doc of a, not of the type.\nint32 a\n");
    assert!(m.sections[0].docs.is_empty());
    assert_eq!(
        m.sections[0].fields[0].docs,
        vec!["Doc of a, not of the type."]
    );
}

#[test]
fn services_and_actions_have_their_parts() {
    let s = parse_interface(
        "# Service doc.\n\nint32 a\n---\n# Response doc.\n\nbool ok\n",
        "srv/S.srv".as_ref(),
        "pkg",
        "S",
        InterfaceKind::Service,
    )
    .unwrap();
    assert_eq!(s.sections.len(), 2);
    assert_eq!(s.sections[0].docs, vec!["Service doc."]);
    assert_eq!(s.sections[1].docs, vec!["Response doc."]);
    assert_eq!(s.sections[1].fields[0].name, "ok");

    let a = parse_interface(
        "int32 goal\n---\n---\nfloat32 progress\n",
        "action/A.action".as_ref(),
        "pkg",
        "A",
        InterfaceKind::Action,
    )
    .unwrap();
    assert_eq!(a.sections.len(), 3);
    assert!(a.sections[1].fields.is_empty());
    assert_eq!(a.sections[2].fields[0].name, "progress");
}

#[test]
fn crlf_line_endings_and_empty_files() {
    let m = msg("int32 a 1\r\n# c\r\nint32 b\r\n");
    assert_eq!(m.sections[0].fields.len(), 2);
    assert_eq!(m.sections[0].fields[1].docs, vec!["c"]);
    let empty = msg("");
    assert!(empty.sections[0].fields.is_empty());
}

#[test]
fn locations_are_one_based_lines_and_columns() {
    let m = msg("\n   int32 a\n");
    assert_eq!(
        m.sections[0].fields[0].location,
        Location { line: 2, column: 4 }
    );
}

// ---- bad lines ----

#[test]
fn unknown_types_are_reported_with_a_hint() {
    assert_err("int32 a\nfloat x\n", 2, 1, "unknown type 'float'");
    assert_err("float x\n", 1, 1, "use float32 or float64");
    assert_err("  int y\n", 1, 3, "use int8, int16, int32 or int64");
    assert_err("time t\n", 1, 1, "builtin_interfaces/Time");
    assert_err("duration t\n", 1, 1, "builtin_interfaces/Duration");
    assert_err("Foo-bar x\n", 1, 1, "unknown type 'Foo-bar'");
}

#[test]
fn bad_nested_type_names() {
    assert_err(
        "Geometry/Pose p\n",
        1,
        1,
        "'Geometry' is not a valid package name",
    );
    assert_err(
        "geometry_msgs/pose p\n",
        1,
        15,
        "'pose' is not a valid type name",
    );
    assert_err("geometry_msgs/msg/Pose p\n", 1, 1, "without 'msg/'");
}

#[test]
fn bad_array_suffixes() {
    assert_err("int32[0] a\n", 1, 7, "at least 1");
    assert_err("int32[-1] a\n", 1, 7, "positive decimal integer");
    assert_err("int32[<=] a\n", 1, 9, "positive decimal integer");
    assert_err("int32[<=x] a\n", 1, 9, "got 'x'");
    assert_err("int32[3 a\n", 1, 6, "malformed array suffix");
    assert_err("int32[3]] a\n", 1, 7, "got '3]'");
    assert_err("int32[99999999999] a\n", 1, 7, "32-bit");
}

#[test]
fn bounds_only_on_strings() {
    assert_err(
        "int32<=5 a\n",
        1,
        1,
        "only 'string' and 'wstring' take an upper bound",
    );
    assert_err("string<=0 a\n", 1, 9, "at least 1");
    assert_err("string<=abc a\n", 1, 9, "positive decimal integer");
}

#[test]
fn missing_or_bad_names() {
    assert_err("int32\n", 1, 6, "expected a field or constant name");
    assert_err("int32   \n", 1, 6, "expected a field or constant name");
    assert_err("int32 Foo\n", 1, 7, "not a valid field name");
    assert_err(
        "int32 FOO\n",
        1,
        7,
        "for a constant write 'TYPE NAME=value'",
    );
    assert_err("int32 foo__bar\n", 1, 7, "not a valid field name");
    assert_err("int32 foo_\n", 1, 7, "not a valid field name");
    assert_err("int32 9a\n", 1, 7, "not a valid field name");
    assert_err("int32 lower=1\n", 1, 7, "not a valid constant name");
    assert_err("int32 A__B=1\n", 1, 7, "not a valid constant name");
}

#[test]
fn duplicates() {
    assert_err("int32 a\nint32 a\n", 2, 7, "'a' is defined twice");
    assert_err("int32 A=1\nint32 A=2\n", 2, 7, "'A' is defined twice");
}

#[test]
fn bad_constants() {
    assert_err("int32[] A=1\n", 1, 1, "cannot be an array");
    assert_err(
        "geometry_msgs/Pose P=1\n",
        1,
        1,
        "constants must be primitives or strings",
    );
    assert_err("int32 A=\n", 1, 9, "has no value");
    assert_err("int32 A= \n", 1, 10, "has no value");
    assert_err(
        "uint8 A=256\n",
        1,
        9,
        "256 is out of range for uint8 (0..=255)",
    );
    assert_err("int8 A=-129\n", 1, 8, "out of range for int8");
    assert_err("uint64 A=-1\n", 1, 10, "out of range for uint64");
    assert_err("int32 A=1.5\n", 1, 9, "not an integer literal");
    assert_err("int32 A=0x\n", 1, 9, "not an integer literal");
    assert_err("bool B=maybe\n", 1, 8, "not a bool value");
    assert_err("float64 F=nan\n", 1, 11, "not a finite float64 value");
    assert_err("float64 F=inf\n", 1, 11, "not a finite float64 value");
    assert_err("float64 F=1.0.0\n", 1, 11, "not a finite float64 value");
    assert_err("float32 F=1e39\n", 1, 11, "out of range for float32");
    assert_err("char C=300\n", 1, 8, "out of range for char");
}

#[test]
fn bad_defaults() {
    assert_err(
        "geometry_msgs/Pose p 1\n",
        1,
        22,
        "only allowed for primitive and string fields",
    );
    assert_err("int32 a x\n", 1, 9, "not an integer literal");
    assert_err(
        "string<=3 s 'abcd'\n",
        1,
        13,
        "4 bytes long, more than the bound 3",
    );
    assert_err("wstring<=1 s 'ab'\n", 1, 14, "2 UTF-16 units long");
    assert_err(
        "int32[3] a [1, 2]\n",
        1,
        12,
        "needs exactly 3 default element(s), got 2",
    );
    assert_err(
        "int32[<=1] a [1, 2]\n",
        1,
        14,
        "at most 1 element(s), the default has 2",
    );
    assert_err("int32[] a 1\n", 1, 11, "must be written as '[a, b, ...]'");
    assert_err("int32[] a [1,,2]\n", 1, 14, "empty element");
    assert_err("int32[] a [1, [2]]\n", 1, 15, "nested brackets");
    assert_err("string[] s [abc]\n", 1, 13, "must be quoted");
    assert_err(
        "string[] s ['abc]\n",
        1,
        12,
        "unterminated string in array default",
    );
    assert_err("string s 'abc\n", 1, 10, "unterminated string literal");
    assert_err(
        "string s 'a' b\n",
        1,
        13,
        "unexpected text after the closing quote: 'b'",
    );
    assert_err("string s 'a\\q'\n", 1, 12, "unknown escape '\\q'");
    assert_err(
        "uint8[] a [1, 256]\n",
        1,
        15,
        "256 is out of range for uint8",
    );
}

#[test]
fn separators() {
    assert_err(
        "int32 a\n---\nint32 b\n",
        2,
        1,
        "a .msg file has only one part",
    );
    let srv = |text: &str| {
        parse_interface(
            text,
            "srv/S.srv".as_ref(),
            "pkg",
            "S",
            InterfaceKind::Service,
        )
        .unwrap_err()
    };
    let e = srv("int32 a\n");
    assert_eq!(e.location.line, 1);
    assert!(e
        .message
        .contains("needs 1 '---' separator line(s) (Request / Response), found 0"));
    let e = srv("int32 a\n---\n---\n");
    assert_eq!(e.location, Location { line: 3, column: 1 });
    assert!(
        e.message.contains("this is separator number 2"),
        "{}",
        e.message
    );
    let e = parse_interface(
        "int32 a\n---\nint32 b\n",
        "action/A.action".as_ref(),
        "pkg",
        "A",
        InterfaceKind::Action,
    )
    .unwrap_err();
    assert!(e
        .message
        .contains("needs 2 '---' separator line(s) (Goal / Result / Feedback), found 1"));
}

#[test]
fn invalid_file_and_package_names() {
    let e = parse_interface(
        "",
        "msg/bad_name.msg".as_ref(),
        "pkg",
        "bad_name",
        InterfaceKind::Message,
    )
    .unwrap_err();
    assert!(e
        .message
        .contains("'bad_name' is not a valid interface name"));
    let e =
        parse_interface("", "msg/T.msg".as_ref(), "Pkg", "T", InterfaceKind::Message).unwrap_err();
    assert!(e.message.contains("'Pkg' is not a valid package name"));
}

#[test]
fn error_display_names_file_line_column_and_points_at_the_column() {
    let e = msg_err("int32 a\nint32[x] b\n");
    let shown = e.to_string();
    assert_eq!(
        shown,
        "msg/T.msg:2:7: array size must be a positive decimal integer, got 'x'\n    \
         | int32[x] b\n    |       ^"
    );
}

#[test]
fn parse_file_reads_kind_and_name_from_the_path() {
    let dir = std::env::temp_dir().join(format!("hitl_idl_parse_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = dir.join("Thing.srv");
    std::fs::write(&good, "int32 a\n---\nbool ok\n").unwrap();
    let iface = hitl_idl_codegen::parse_file(&good, "pkg").unwrap();
    assert_eq!(iface.kind, InterfaceKind::Service);
    assert_eq!(iface.name, "Thing");
    let other = dir.join("Thing.txt");
    std::fs::write(&other, "").unwrap();
    let e = hitl_idl_codegen::parse_file(&other, "pkg").unwrap_err();
    assert!(e.to_string().contains("not an interface file"));
    let bad = dir.join("Bad.msg");
    std::fs::write(&bad, "int32 a\nint33 b\n").unwrap();
    let e = hitl_idl_codegen::parse_file(&bad, "pkg").unwrap_err();
    assert!(e
        .to_string()
        .starts_with(&format!("{}:2:1: unknown type 'int33'", bad.display())));
    std::fs::remove_dir_all(&dir).unwrap();
}
