//! The one query-string parser of the project (`?a=b&token=...`), shared by the bridge, the
//! page and the CLI: `application/x-www-form-urlencoded` as browsers write it, with
//! percent-decoding (`form_urlencoded`, the `url` crate's parser).

/// The first value of `name` in `query` (with or without the leading `?`), percent-decoded.
pub fn param(query: &str, name: &str) -> Option<String> {
    let query = query.strip_prefix('?').unwrap_or(query);
    form_urlencoded::parse(query.as_bytes())
        .find(|(k, _)| k == name)
        .map(|(_, v)| v.into_owned())
}

#[cfg(test)]
mod tests {
    use super::param;

    #[test]
    fn values_are_found_and_percent_decoded() {
        assert_eq!(param("?token=abc&backend=cpu", "backend").as_deref(), Some("cpu"));
        assert_eq!(param("token=abc", "token").as_deref(), Some("abc"));
        assert_eq!(param("?token=a%2Fb%20c+d", "token").as_deref(), Some("a/b c d"));
        assert_eq!(
            param("?bridge=ws%3A%2F%2F127.0.0.1%3A8080", "bridge").as_deref(),
            Some("ws://127.0.0.1:8080")
        );
        assert_eq!(param("?token=first&token=second", "token").as_deref(), Some("first"));
        assert_eq!(param("?token=", "token").as_deref(), Some(""));
        assert_eq!(param("?tokens=x", "token"), None);
        assert_eq!(param("", "token"), None);
    }
}
