//! S-expression reader with source locations (the lexical layer under PDDL and stream files).

use std::fmt;
use std::sync::Arc;

use crate::error::ParseError;

/// A position in a source file: 1-based line and column (columns count characters).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// File name as given to the parser (a path or a label such as `<string>`).
    pub file: Arc<str>,
    /// 1-based line.
    pub line: u32,
    /// 1-based column, in characters.
    pub column: u32,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.file, self.line, self.column)
    }
}

/// One node of an s-expression: an atom (symbol, variable, keyword or number) or a list.
#[derive(Debug, Clone, PartialEq)]
pub enum SExpr {
    /// A symbol, lower-cased (PDDL is case-insensitive).
    Atom(String, Location),
    /// A parenthesised list; the location is that of the opening parenthesis.
    List(Vec<SExpr>, Location),
}

impl SExpr {
    /// Where this node starts.
    pub fn location(&self) -> &Location {
        match self {
            SExpr::Atom(_, l) | SExpr::List(_, l) => l,
        }
    }
    /// The atom's text, if this is an atom.
    pub fn as_atom(&self) -> Option<&str> {
        match self {
            SExpr::Atom(s, _) => Some(s),
            SExpr::List(..) => None,
        }
    }
    /// The list's items, if this is a list.
    pub fn as_list(&self) -> Option<&[SExpr]> {
        match self {
            SExpr::List(v, _) => Some(v),
            SExpr::Atom(..) => None,
        }
    }
}

/// Reads every top-level s-expression of `text`. `;` starts a comment that runs to the line's end.
pub fn parse_all(file: &str, text: &str) -> Result<Vec<SExpr>, ParseError> {
    let file: Arc<str> = Arc::from(file);
    let mut stack: Vec<(Vec<SExpr>, Location)> = Vec::new();
    let mut top = Vec::new();
    let mut line = 1u32;
    let mut column = 1u32;
    let mut chars = text.chars().peekable();
    let loc = |line, column| Location {
        file: file.clone(),
        line,
        column,
    };
    while let Some(&c) = chars.peek() {
        match c {
            '\n' => {
                chars.next();
                line += 1;
                column = 1;
            }
            c if c.is_whitespace() => {
                chars.next();
                column += 1;
            }
            ';' => {
                while let Some(&c) = chars.peek() {
                    if c == '\n' {
                        break;
                    }
                    chars.next();
                    column += 1;
                }
            }
            '(' => {
                chars.next();
                stack.push((Vec::new(), loc(line, column)));
                column += 1;
            }
            ')' => {
                chars.next();
                let Some((items, start)) = stack.pop() else {
                    return Err(ParseError::new(loc(line, column), "unmatched ')'"));
                };
                column += 1;
                let node = SExpr::List(items, start);
                match stack.last_mut() {
                    Some((parent, _)) => parent.push(node),
                    None => top.push(node),
                }
            }
            _ => {
                let start = loc(line, column);
                let mut s = String::new();
                while let Some(&c) = chars.peek() {
                    if c.is_whitespace() || c == '(' || c == ')' || c == ';' {
                        break;
                    }
                    s.extend(c.to_lowercase());
                    chars.next();
                    column += 1;
                }
                let node = SExpr::Atom(s, start);
                match stack.last_mut() {
                    Some((parent, _)) => parent.push(node),
                    None => top.push(node),
                }
            }
        }
    }
    if let Some((_, start)) = stack.pop() {
        return Err(ParseError::new(start, "'(' is never closed"));
    }
    Ok(top)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locations_and_comments() {
        let e = parse_all("f", "; c\n (a ?B\n  (c))").unwrap();
        let l = e[0].as_list().unwrap();
        assert_eq!(e[0].location().line, 2);
        assert_eq!(e[0].location().column, 2);
        assert_eq!(l[1].as_atom(), Some("?b"));
        assert_eq!(l[2].location().line, 3);
        assert_eq!(l[2].location().column, 3);
    }

    #[test]
    fn unbalanced() {
        let err = parse_all("f", "(a\n (b)").unwrap_err();
        assert_eq!((err.location.line, err.location.column), (1, 1));
        let err = parse_all("f", "(a))").unwrap_err();
        assert_eq!((err.location.line, err.location.column), (1, 4));
    }
}
