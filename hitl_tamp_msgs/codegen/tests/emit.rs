//! Generator tests: type resolution and its errors, recursion and collision checks, folder
//! scanning, and the shape of the emitted code. (That the emitted code compiles and encodes
//! correctly is tested in hitl_tamp_msgs, which builds it.)

use std::path::{Path, PathBuf};

use hitl_idl_codegen::{
    parse_interface, CodegenError, EmitOptions, ExternalPackage, Generator, InterfaceKind,
};

fn options() -> EmitOptions {
    EmitOptions {
        runtime_path: "crate::rt".into(),
        ros2_client_feature: Some("ros2-client".into()),
        uuid_type: "ext::Uuid".into(),
        time_type: "ext::Time".into(),
    }
}

fn generator() -> Generator {
    let mut g = Generator::new(options());
    g.add_external(ExternalPackage::new(
        "geometry_msgs",
        "::ext::geometry_msgs::msg",
        &["Pose", "Point"],
    ));
    g
}

fn add(g: &mut Generator, package: &str, file: &str, text: &str) {
    let path = Path::new(file);
    let kind = match path.extension().and_then(|e| e.to_str()) {
        Some("msg") => InterfaceKind::Message,
        Some("srv") => InterfaceKind::Service,
        _ => InterfaceKind::Action,
    };
    let name = path.file_stem().unwrap().to_str().unwrap();
    let iface = parse_interface(text, path, package, name, kind).unwrap_or_else(|e| panic!("{e}"));
    g.add_interface("crate", iface).unwrap();
}

fn unresolved(g: &Generator, package: &str) -> String {
    match g.emit_package(package) {
        Err(e @ CodegenError::UnresolvedType { .. }) => e.to_string(),
        other => panic!("expected an unresolved type, got {other:?}"),
    }
}

#[test]
fn resolves_local_external_and_same_package_types() {
    let mut g = generator();
    add(
        &mut g,
        "pkg",
        "msg/A.msg",
        "B b\npkg/B[2] bs\ngeometry_msgs/Pose p\n",
    );
    add(&mut g, "pkg", "msg/B.msg", "int32 x\n");
    let code = g.emit_package("pkg").unwrap();
    assert!(code.contains("pub b: crate::msg::B,"), "{code}");
    assert!(code.contains("pub bs: [crate::msg::B; 2],"));
    assert!(code.contains("pub p: ::ext::geometry_msgs::msg::Pose,"));
    // Local nested types are validated, external ones are not.
    assert!(code.contains("crate::rt::Validate::validate(&self.b)"));
    assert!(!code.contains("validate(&self.p)"));
}

#[test]
fn local_definitions_take_precedence_over_external_ones() {
    let mut g = generator();
    add(&mut g, "geometry_msgs", "msg/Pose.msg", "float64 x\n");
    add(
        &mut g,
        "pkg",
        "msg/A.msg",
        "geometry_msgs/Pose p\ngeometry_msgs/Point q\n",
    );
    let code = g.emit_package("pkg").unwrap();
    assert!(code.contains("pub p: crate::msg::Pose,"), "{code}");
    assert!(code.contains("pub q: ::ext::geometry_msgs::msg::Point,"));
}

#[test]
fn unresolved_types_name_file_line_and_column() {
    let mut g = generator();
    add(&mut g, "pkg", "msg/A.msg", "int32 a\n  Missing m\n");
    assert_eq!(
        unresolved(&g, "pkg"),
        "msg/A.msg:2:3: unknown type 'Missing': package 'pkg' has no message 'Missing'"
    );

    let mut g = generator();
    add(&mut g, "pkg", "msg/A.msg", "geometry_msgs/Poze p\n");
    let e = unresolved(&g, "pkg");
    assert!(
        e.starts_with("msg/A.msg:1:1: unknown type 'geometry_msgs/Poze'"),
        "{e}"
    );
    assert!(e.contains("(it has: Point, Pose)"), "{e}");

    let mut g = generator();
    add(&mut g, "pkg", "msg/A.msg", "nav_msgs/Odometry o\n");
    let e = unresolved(&g, "pkg");
    assert!(e.contains("unknown package 'nav_msgs'"), "{e}");
    assert!(e.contains("known packages: geometry_msgs, pkg"), "{e}");

    let mut g = generator();
    add(&mut g, "pkg", "msg/A.msg", "Header header\n");
    assert!(unresolved(&g, "pkg").contains("in ROS 2 write 'std_msgs/Header'"));
}

#[test]
fn services_and_actions_may_only_nest_messages() {
    // A same-package reference in a .srv means a message of the package, not another service.
    let mut g = generator();
    add(&mut g, "pkg", "srv/S.srv", "int32 a\n---\nbool ok\n");
    add(&mut g, "pkg", "srv/T.srv", "S s\n---\n");
    assert!(unresolved(&g, "pkg").starts_with("srv/T.srv:1:1: unknown type 'S'"));
}

#[test]
fn recursive_types_are_rejected() {
    let mut g = generator();
    add(&mut g, "pkg", "msg/A.msg", "B[] b\n");
    add(&mut g, "pkg", "msg/B.msg", "int32 x\nC c\n");
    add(&mut g, "pkg", "msg/C.msg", "A a\n");
    let e = g.emit_package("pkg").unwrap_err();
    assert!(matches!(e, CodegenError::RecursiveType { .. }));
    assert_eq!(
        e.to_string(),
        "msg/C.msg:1:1: recursive message types: pkg/A -> pkg/B -> pkg/C -> pkg/A"
    );

    let mut g = generator();
    add(&mut g, "pkg", "msg/A.msg", "A[] children\n");
    assert!(g
        .emit_package("pkg")
        .unwrap_err()
        .to_string()
        .contains("pkg/A -> pkg/A"));
}

#[test]
fn colliding_rust_names_are_rejected() {
    let mut g = generator();
    add(&mut g, "pkg", "srv/Foo.srv", "---\n");
    add(&mut g, "pkg", "srv/FooRequest.srv", "---\n");
    let e = g.emit_package("pkg").unwrap_err();
    assert!(
        matches!(&e, CodegenError::DuplicateType { rust_name, .. } if rust_name == "FooRequest"),
        "{e}"
    );

    let mut g = generator();
    add(&mut g, "pkg", "msg/A.msg", "");
    let again = parse_interface(
        "",
        "other/A.msg".as_ref(),
        "pkg",
        "A",
        InterfaceKind::Message,
    )
    .unwrap();
    assert!(matches!(
        g.add_interface("crate", again),
        Err(CodegenError::DuplicateType { .. })
    ));
}

#[test]
fn unknown_package_to_emit() {
    let g = generator();
    assert_eq!(
        g.emit_package("nope").unwrap_err().to_string(),
        "no interfaces were added for package 'nope'"
    );
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hitl_idl_emit_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn package_dirs_are_scanned_and_checked() {
    let dir = temp_dir("scan");
    std::fs::create_dir_all(dir.join("msg")).unwrap();
    std::fs::create_dir_all(dir.join("srv")).unwrap();
    std::fs::write(dir.join("msg/B.msg"), "int32 x\n").unwrap();
    std::fs::write(dir.join("msg/A.msg"), "B b\n").unwrap();
    std::fs::write(dir.join("srv/S.srv"), "A a\n---\n").unwrap();
    let mut g = generator();
    let files = g.add_package_dir("pkg", "crate", &dir).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|p| p.strip_prefix(&dir).unwrap().display().to_string())
        .collect();
    assert_eq!(names, ["msg/A.msg", "msg/B.msg", "srv/S.srv"]);
    let code = g.emit_package("pkg").unwrap();
    assert!(code.contains("pub mod msg {") && code.contains("pub mod srv {"));
    assert!(!code.contains("pub mod action {"));

    // A .srv in msg/ and a stray file are errors, not skipped.
    std::fs::write(dir.join("msg/Wrong.srv"), "---\n").unwrap();
    let e = generator()
        .add_package_dir("pkg", "crate", &dir)
        .unwrap_err();
    assert!(
        e.to_string()
            .ends_with("a .srv file does not belong in the 'msg/' folder"),
        "{e}"
    );
    std::fs::remove_file(dir.join("msg/Wrong.srv")).unwrap();
    std::fs::write(dir.join("msg/notes.txt"), "").unwrap();
    let e = generator()
        .add_package_dir("pkg", "crate", &dir)
        .unwrap_err();
    assert!(e.to_string().contains("not an interface file"), "{e}");
    std::fs::remove_file(dir.join("msg/notes.txt")).unwrap();

    // A syntax error names the real file.
    std::fs::write(dir.join("msg/C.msg"), "int32 ok\nint32 Bad\n").unwrap();
    let e = generator()
        .add_package_dir("pkg", "crate", &dir)
        .unwrap_err();
    assert!(
        e.to_string().starts_with(&format!(
            "{}:2:7: 'Bad' is not a valid field name",
            dir.join("msg/C.msg").display()
        )),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn emitted_code_shape() {
    let mut g = generator();
    add(
        &mut g,
        "pkg",
        "msg/M.msg",
        "# Doc with [brackets] and <tags> and `code [x]`.\n\n\
         uint8 K=3  # a constant\n\
         float32 f 1\n\
         float64[2] v [0.5, 2]\n\
         uint8[] data\n\
         byte[<=8] small\n\
         uint8[4] four\n\
         string<=5 name \"ab\"\n\
         string[] names ['x']\n\
         wstring w\n\
         int32 type\n\
         bool crate\n",
    );
    add(&mut g, "pkg", "action/Do.action", "int32 n\n---\n---\n");
    let code = g.emit_package("pkg").unwrap();
    for needle in [
        "#[doc = \" Doc with \\\\[brackets\\\\] and \\\\<tags\\\\> and `code [x]`.\"]",
        "pub const K: u8 = 3;",
        "f: 1.0,",
        "v: [0.5, 2.0],",
        "#[serde(with = \"crate::rt::byte_seq\")]\n        pub data: ::std::vec::Vec<u8>,",
        "#[serde(with = \"crate::rt::byte_seq\")]\n        pub small: ::std::vec::Vec<u8>,",
        "#[serde(with = \"crate::rt::fixed_array\")]\n        pub four: [u8; 4],",
        "name: ::std::string::String::from(\"ab\"),",
        "names: ::std::vec![::std::string::String::from(\"x\")],",
        "pub w: crate::rt::WString,",
        "pub r#type: i32,",
        "#[serde(rename = \"crate\")]\n        pub crate_: bool,",
        "crate::rt::check_str(&self.name, 5)",
        "crate::rt::check_len(self.small.len(), 8)",
        "impl crate::rt::RosMessage for M {}",
        "const NAMESPACE: &'static str = \"msg\";",
        "#[cfg(feature = \"ros2-client\")]\n    impl ::ros2_client::Message for M {}",
        // Action: parts, wrappers and marker.
        "pub struct DoGoal {",
        "const NAME: &'static str = \"Do_Goal\";",
        "pub structure_needs_at_least_one_member: u8,",
        "pub struct DoSendGoalRequest {",
        "pub goal_id: ext::Uuid,",
        "pub stamp: ext::Time,",
        "const NAME: &'static str = \"Do_FeedbackMessage\";",
        "impl crate::rt::RosAction for Do {",
        "type GetResultResponse = DoGetResultResponse;",
    ] {
        assert!(code.contains(needle), "missing {needle:?} in\n{code}");
    }
    // Without a feature name, no ros2_client impls.
    let mut plain = Generator::new(EmitOptions {
        ros2_client_feature: None,
        ..options()
    });
    plain
        .add_interface(
            "crate",
            parse_interface(
                "int32 a\n",
                "msg/P.msg".as_ref(),
                "pkg",
                "P",
                InterfaceKind::Message,
            )
            .unwrap(),
        )
        .unwrap();
    assert!(!plain.emit_package("pkg").unwrap().contains("ros2_client"));
}
