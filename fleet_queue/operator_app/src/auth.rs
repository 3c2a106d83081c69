//! Request checks: the token (constant-time), the token cookie, the WebSocket `Origin`, and
//! base64 for the page's Content-Security-Policy hashes.

/// The cookie that carries the token after the first visit (so the page can drop the token from
/// its URL and still reload).
pub const COOKIE: &str = "operator_app_token";

/// Constant-time equality of two byte strings (time depends on the lengths only).
pub fn token_eq(given: &[u8], expected: &[u8]) -> bool {
    if given.len() != expected.len() {
        return false;
    }
    given
        .iter()
        .zip(expected)
        .fold(0u8, |acc, (a, b)| acc | (a ^ b))
        == 0
}

/// The value of `name` in a `Cookie` header.
pub fn cookie_value<'a>(header: &'a str, name: &str) -> Option<&'a str> {
    header.split(';').find_map(|kv| {
        let (k, v) = kv.trim().split_once('=')?;
        (k == name).then_some(v)
    })
}

/// The value of `name` in a URL query string (no percent-decoding: tokens are hex).
pub fn query_value<'a>(query: &'a str, name: &str) -> Option<&'a str> {
    query.split('&').find_map(|kv| {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        (k == name).then_some(v)
    })
}

/// Whether a WebSocket request's `Origin` is the page's own: `https://` + the `Host` it was
/// sent to. A page from anywhere else (a cross-site WebSocket, which browsers allow and which
/// would carry the cookie) is refused.
pub fn origin_ok(origin: Option<&str>, host: Option<&str>) -> bool {
    match (origin, host) {
        (Some(o), Some(h)) if !h.is_empty() => o
            .strip_prefix("https://")
            .is_some_and(|rest| rest.eq_ignore_ascii_case(h)),
        _ => false,
    }
}

/// Standard base64 with padding.
pub fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18u32, 12, 6, 0].into_iter().enumerate() {
            if i <= chunk.len() {
                out.push(char::from(T[((n >> shift) & 63) as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Hex of bytes, lower case (tokens, fingerprints).
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The inline `<script>` and `<style>` bodies of a page (for CSP hashes), in order.
pub fn inline_blocks<'a>(html: &'a str, tag: &str) -> Vec<&'a str> {
    let open = format!("<{tag}>");
    let close = format!("</{tag}>");
    let mut out = Vec::new();
    let mut rest = html;
    while let Some(i) = rest.find(&open) {
        let body = &rest[i + open.len()..];
        let Some(j) = body.find(&close) else { break };
        out.push(&body[..j]);
        rest = &body[j + close.len()..];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_compare_exactly() {
        assert!(token_eq(b"abc", b"abc"));
        assert!(!token_eq(b"abd", b"abc"));
        assert!(!token_eq(b"ab", b"abc"));
        assert!(!token_eq(b"", b"abc"));
    }

    #[test]
    fn cookies_and_queries() {
        assert_eq!(
            cookie_value("a=1; operator_app_token=xyz; b=2", COOKIE),
            Some("xyz")
        );
        assert_eq!(cookie_value("a=1", COOKIE), None);
        assert_eq!(query_value("token=t0k&takeover=1", "token"), Some("t0k"));
        assert_eq!(query_value("takeover", "takeover"), Some(""));
        assert_eq!(query_value("x=1", "token"), None);
    }

    #[test]
    fn origin_must_be_the_page_itself() {
        assert!(origin_ok(
            Some("https://192.168.1.5:8443"),
            Some("192.168.1.5:8443")
        ));
        assert!(!origin_ok(
            Some("http://192.168.1.5:8443"),
            Some("192.168.1.5:8443")
        ));
        assert!(!origin_ok(
            Some("https://evil.example"),
            Some("192.168.1.5:8443")
        ));
        assert!(!origin_ok(None, Some("h:1")));
        assert!(!origin_ok(Some("https://h:1"), None));
        assert!(!origin_ok(Some("https://"), Some("")));
    }

    #[test]
    fn base64_and_hex() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
        assert_eq!(hex(&[0, 171, 255]), "00abff");
    }

    #[test]
    fn inline_blocks_are_found() {
        let html = "<style>a{}</style><p>x</p><script>let a=1;</script><script>b()</script>";
        assert_eq!(inline_blocks(html, "style"), vec!["a{}"]);
        assert_eq!(inline_blocks(html, "script"), vec!["let a=1;", "b()"]);
    }
}
