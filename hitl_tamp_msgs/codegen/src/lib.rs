//! Generator of Rust types from ROS 2 interface files (`.msg`, `.srv`, `.action`).
//!
//! `hitl_tamp_msgs`' build script runs it over the package's `msg/`, `srv/` and `action/`
//! folders and over the standard interfaces the project carries itself. It is pure Rust with no
//! ROS dependency.
//!
//! # Grammar
//!
//! One statement per line; `#` starts a comment (except inside a quoted string):
//!
//! - blank lines and comment lines; a comment block at the top of a file (or of a `.srv` /
//!   `.action` part), followed by a blank line, documents the type; other comment lines and a
//!   trailing comment document the item that follows / carries them;
//! - `---` separates the request and response of a `.srv`, and the goal, result and feedback of
//!   an `.action`;
//! - constants `TYPE NAME=value`, for primitive, `string` and `wstring` types;
//! - fields `TYPE name` or `TYPE name default`, where `TYPE` is a primitive (`bool`, `byte`,
//!   `char`, `float32`, `float64`, `int8`…`uint64`), `string`, `wstring`, `string<=N`,
//!   `wstring<=N`, `pkg/Type` or a same-package `Type`, optionally followed by `[]`
//!   (unbounded sequence), `[N]` (fixed-size array) or `[<=N]` (bounded sequence);
//! - default values for primitive and string fields: `true`/`false`/`1`/`0`, integers (decimal
//!   or `0x`/`0o`/`0b`), finite floats, quoted strings (`'…'` or `"…"` with `\\ \' \" \n \t`
//!   escapes; a scalar string may also be unquoted) and arrays `[a, b, …]`.
//!
//! Names are checked as ROS does (fields `lower_snake`, constants `UPPER_SNAKE`, types
//! `UpperCamel`), values are range-checked against their type, array defaults against their
//! size or bound. Anything the parser cannot handle is a [`ParseError`] naming the file, line and
//! column; nothing is skipped.
//!
//! # Generated code
//!
//! See [`Generator`]: one Rust struct per message / request / response / goal / result /
//! feedback (plus the action's wrapper messages), serde `Serialize`/`Deserialize`,
//! `Debug`, `Clone`, `PartialEq`, a `Default` that honours the IDL defaults, constants as
//! associated consts, doc comments from the IDL comments, and the ROS type names through traits
//! of a small runtime module that the including crate provides (see [`EmitOptions`]).

pub mod ast;
mod emit;
pub mod parse;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use ast::{Interface, InterfaceKind, Location};
pub use parse::{parse_file, parse_interface, ParseError};

/// Everything that can go wrong while generating code.
#[derive(Debug, thiserror::Error)]
pub enum CodegenError {
    /// A file or folder could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An interface file has a syntax or validity error.
    #[error("{0}")]
    Parse(#[from] ParseError),
    /// A file in `msg/`, `srv/` or `action/` has an extension the generator does not know.
    #[error("{}: not an interface file (expected .msg, .srv or .action)", path.display())]
    UnknownExtension {
        /// The file.
        path: PathBuf,
    },
    /// A file in a `msg/`, `srv/` or `action/` folder has the wrong kind for that folder.
    #[error("{}: a .{found} file does not belong in the '{folder}/' folder", path.display())]
    MisplacedFile {
        /// The file.
        path: PathBuf,
        /// Its extension.
        found: String,
        /// The folder it is in.
        folder: String,
    },
    /// A field refers to a message type that is neither generated nor known externally.
    #[error("{}:{}:{}: {message}", file.display(), location.line, location.column)]
    UnresolvedType {
        /// The file with the reference.
        file: PathBuf,
        /// Where the reference is.
        location: Location,
        /// What was looked for and where.
        message: String,
    },
    /// Two interfaces would generate the same Rust type.
    #[error(
        "{}: '{rust_name}' in package '{package}' is also generated from {}",
        second.display(),
        first.display()
    )]
    DuplicateType {
        /// The package.
        package: String,
        /// The Rust type name that collides.
        rust_name: String,
        /// The file that defined it first.
        first: PathBuf,
        /// The file that defines it again.
        second: PathBuf,
    },
    /// Message types contain each other (ROS does not allow recursive types).
    #[error("{}:{}:{}: recursive message types: {cycle}", file.display(), location.line, location.column)]
    RecursiveType {
        /// The file with the field that closes the cycle.
        file: PathBuf,
        /// The field's location.
        location: Location,
        /// The cycle, e.g. `pkg/A -> pkg/B -> pkg/A`.
        cycle: String,
    },
    /// [`Generator::emit_package`] was asked for a package it has no files of.
    #[error("no interfaces were added for package '{0}'")]
    UnknownPackage(String),
}

/// Where a package's types live when they are not generated here (e.g. the standard interfaces
/// of `ros2-interfaces-jazzy-serde`).
#[derive(Debug, Clone)]
pub struct ExternalPackage {
    /// The ROS package name, e.g. `geometry_msgs`.
    pub name: String,
    /// The Rust module holding its message types, e.g.
    /// `::ros2_interfaces_jazzy_serde::geometry_msgs::msg`.
    pub rust_module: String,
    /// The message types it has; a reference to any other name is an error at generation time
    /// (rather than a compile error in generated code). `None` accepts any name.
    pub known_types: Option<Vec<String>>,
}

impl ExternalPackage {
    /// An external package whose message types are `rust_module::Name`, for the given names.
    pub fn new(name: &str, rust_module: &str, known_types: &[&str]) -> Self {
        ExternalPackage {
            name: name.to_owned(),
            rust_module: rust_module.to_owned(),
            known_types: Some(known_types.iter().map(|s| (*s).to_owned()).collect()),
        }
    }
}

/// Options for the emitted code.
#[derive(Debug, Clone)]
pub struct EmitOptions {
    /// Path of the runtime module the generated code uses, e.g. `crate::runtime`. It must
    /// provide the traits `RosTypeName`, `RosMessage`, `RosService`, `RosAction`, `Validate`,
    /// the type `WString`, the error `BoundsError` with `in_field`/`at_index`, the functions
    /// `check_str`, `check_wstr`, `check_len`, and the serde helper modules `fixed_array` and
    /// `byte_seq` (see `hitl_tamp_msgs::runtime`).
    pub runtime_path: String,
    /// A cargo feature under which `impl ::ros2_client::Message` is emitted for every type;
    /// `None` emits no such impls.
    pub ros2_client_feature: Option<String>,
    /// Package and Rust module of `unique_identifier_msgs/UUID` and `builtin_interfaces/Time`,
    /// used by the action wrapper types (`SendGoal`, `GetResult`, `FeedbackMessage`).
    pub uuid_type: String,
    /// Rust path of `builtin_interfaces/Time`.
    pub time_type: String,
}

/// A package whose types are generated.
#[derive(Debug, Clone)]
struct LocalPackage {
    rust_module: String,
    interfaces: Vec<Interface>,
}

/// Collects interface files and emits Rust code for them.
///
/// ```
/// use hitl_idl_codegen::{EmitOptions, Generator, InterfaceKind, parse_interface};
/// let mut g = Generator::new(EmitOptions {
///     runtime_path: "crate::runtime".into(),
///     ros2_client_feature: None,
///     uuid_type: "crate::Uuid".into(),
///     time_type: "crate::Time".into(),
/// });
/// let iface = parse_interface("int32 x 5\n", "msg/P.msg".as_ref(), "demo", "P",
///     InterfaceKind::Message).unwrap();
/// g.add_interface("crate", iface).unwrap();
/// let code = g.emit_package("demo").unwrap();
/// assert!(code.contains("pub struct P"));
/// ```
#[derive(Debug, Clone)]
pub struct Generator {
    options: EmitOptions,
    locals: BTreeMap<String, LocalPackage>,
    externals: BTreeMap<String, ExternalPackage>,
}

impl Generator {
    /// A generator with no packages yet.
    pub fn new(options: EmitOptions) -> Self {
        Generator {
            options,
            locals: BTreeMap::new(),
            externals: BTreeMap::new(),
        }
    }

    /// Declares a package whose types come from elsewhere. Types generated here take precedence
    /// over external types of the same package and name.
    pub fn add_external(&mut self, package: ExternalPackage) {
        self.externals.insert(package.name.clone(), package);
    }

    /// Adds one parsed interface; `rust_module` is the module that will hold the package's
    /// `msg`/`srv`/`action` modules (e.g. `crate` or `crate::std_ext::sensor_msgs`).
    pub fn add_interface(
        &mut self,
        rust_module: &str,
        iface: Interface,
    ) -> Result<(), CodegenError> {
        let local = self
            .locals
            .entry(iface.package.clone())
            .or_insert_with(|| LocalPackage {
                rust_module: rust_module.to_owned(),
                interfaces: Vec::new(),
            });
        if let Some(prev) = local
            .interfaces
            .iter()
            .find(|i| i.name == iface.name && i.kind == iface.kind)
        {
            return Err(CodegenError::DuplicateType {
                package: iface.package.clone(),
                rust_name: iface.name.clone(),
                first: prev.file.clone(),
                second: iface.file,
            });
        }
        local.interfaces.push(iface);
        Ok(())
    }

    /// Parses every `.msg`, `.srv` and `.action` file in `dir/msg`, `dir/srv` and `dir/action`
    /// (folders that do not exist are skipped) as interfaces of `package`. Returns the files
    /// read, sorted, so a build script can print `cargo:rerun-if-changed` for them.
    pub fn add_package_dir(
        &mut self,
        package: &str,
        rust_module: &str,
        dir: &Path,
    ) -> Result<Vec<PathBuf>, CodegenError> {
        let mut read = Vec::new();
        for kind in [
            InterfaceKind::Message,
            InterfaceKind::Service,
            InterfaceKind::Action,
        ] {
            let folder = dir.join(kind.namespace());
            if !folder.is_dir() {
                continue;
            }
            let entries = std::fs::read_dir(&folder).map_err(|source| CodegenError::Io {
                path: folder.clone(),
                source,
            })?;
            let mut files = Vec::new();
            for entry in entries {
                let entry = entry.map_err(|source| CodegenError::Io {
                    path: folder.clone(),
                    source,
                })?;
                let path = entry.path();
                if path.is_file() {
                    files.push(path);
                }
            }
            files.sort();
            for path in files {
                let ext = path
                    .extension()
                    .and_then(|e| e.to_str())
                    .unwrap_or_default()
                    .to_owned();
                if ext != kind.extension() {
                    return Err(if matches!(ext.as_str(), "msg" | "srv" | "action") {
                        CodegenError::MisplacedFile {
                            path,
                            found: ext,
                            folder: kind.namespace().to_owned(),
                        }
                    } else {
                        CodegenError::UnknownExtension { path }
                    });
                }
                let iface = parse_file(&path, package)?;
                self.add_interface(rust_module, iface)?;
                read.push(path);
            }
        }
        Ok(read)
    }

    /// Emits the Rust code of one package: `pub mod msg`, `pub mod srv` and `pub mod action`
    /// (those that have types), meant to be `include!`d in the module given to
    /// [`Generator::add_interface`].
    pub fn emit_package(&self, package: &str) -> Result<String, CodegenError> {
        let local = self
            .locals
            .get(package)
            .ok_or_else(|| CodegenError::UnknownPackage(package.to_owned()))?;
        self.check_recursion()?;
        emit::emit_package(self, package, local)
    }

    /// The packages added with [`Generator::add_interface`] / [`Generator::add_package_dir`].
    pub fn packages(&self) -> impl Iterator<Item = &str> {
        self.locals.keys().map(String::as_str)
    }

    /// Resolves a type reference made in `from_package` to a Rust path, or explains why not.
    fn resolve(&self, from_package: &str, reference: &ast::TypeRef) -> Result<Resolved, String> {
        let package = reference.package.as_deref().unwrap_or(from_package);
        if let Some(local) = self.locals.get(package) {
            if local
                .interfaces
                .iter()
                .any(|i| i.kind == InterfaceKind::Message && i.name == reference.name)
            {
                return Ok(Resolved {
                    path: format!("{}::msg::{}", local.rust_module, reference.name),
                    local: true,
                });
            }
        }
        if let Some(ext) = self.externals.get(package) {
            let known = ext
                .known_types
                .as_ref()
                .is_none_or(|names| names.contains(&reference.name));
            if known {
                return Ok(Resolved {
                    path: format!("{}::{}", ext.rust_module, reference.name),
                    local: false,
                });
            }
            let mut names = ext.known_types.clone().unwrap_or_default();
            if let Some(local) = self.locals.get(package) {
                names.extend(
                    local
                        .interfaces
                        .iter()
                        .filter(|i| i.kind == InterfaceKind::Message)
                        .map(|i| i.name.clone()),
                );
            }
            names.sort();
            return Err(format!(
                "unknown type '{package}/{}': package '{package}' has no such message (it has: {})",
                reference.name,
                names.join(", ")
            ));
        }
        if self.locals.contains_key(package) {
            let hint = if reference.package.is_none() && reference.name == "Header" {
                " (in ROS 2 write 'std_msgs/Header')"
            } else {
                ""
            };
            return Err(format!(
                "unknown type '{}': package '{package}' has no message '{}'{hint}",
                reference, reference.name
            ));
        }
        let mut known: Vec<&str> = self
            .locals
            .keys()
            .chain(self.externals.keys())
            .map(String::as_str)
            .collect();
        known.sort_unstable();
        known.dedup();
        Err(format!(
            "unknown package '{package}' in type '{reference}' (known packages: {})",
            known.join(", ")
        ))
    }

    /// Rejects message types that contain themselves, directly or through others.
    fn check_recursion(&self) -> Result<(), CodegenError> {
        // Nodes: (package, message name). Edges: fields of local message types.
        let mut state: BTreeMap<(String, String), u8> = BTreeMap::new();
        for (package, local) in &self.locals {
            for iface in local
                .interfaces
                .iter()
                .filter(|i| i.kind == InterfaceKind::Message)
            {
                let mut stack = Vec::new();
                self.visit(package, iface, &mut state, &mut stack)?;
            }
        }
        Ok(())
    }

    fn visit(
        &self,
        package: &str,
        iface: &Interface,
        state: &mut BTreeMap<(String, String), u8>,
        stack: &mut Vec<String>,
    ) -> Result<(), CodegenError> {
        let key = (package.to_owned(), iface.name.clone());
        match state.get(&key) {
            Some(2) => return Ok(()),
            Some(_) => unreachable!("a node on the stack is reported where its edge is found"),
            None => {}
        }
        state.insert(key.clone(), 1);
        stack.push(format!("{package}/{}", iface.name));
        for field in iface.sections.iter().flat_map(|s| &s.fields) {
            let ast::BaseType::Named(reference) = &field.ty.base else {
                continue;
            };
            let target_pkg = reference.package.as_deref().unwrap_or(package);
            let Some(target) = self.locals.get(target_pkg).and_then(|l| {
                l.interfaces
                    .iter()
                    .find(|i| i.kind == InterfaceKind::Message && i.name == reference.name)
            }) else {
                continue;
            };
            let target_key = (target_pkg.to_owned(), target.name.clone());
            if state.get(&target_key) == Some(&1) {
                let start = stack
                    .iter()
                    .position(|s| *s == format!("{target_pkg}/{}", target.name))
                    .unwrap_or(0);
                let mut cycle: Vec<String> = stack[start..].to_vec();
                cycle.push(format!("{target_pkg}/{}", target.name));
                return Err(CodegenError::RecursiveType {
                    file: iface.file.clone(),
                    location: field.location,
                    cycle: cycle.join(" -> "),
                });
            }
            self.visit(target_pkg, target, state, stack)?;
        }
        stack.pop();
        state.insert(key, 2);
        Ok(())
    }
}

/// A resolved message type.
struct Resolved {
    /// Rust path.
    path: String,
    /// Whether it is generated here (and so has `validate()`).
    local: bool,
}
