//! Where the page finds its bridge: its own origin when the bridge serves the page, or any
//! bridge named in the URL (`?bridge=ws://127.0.0.1:8080&token=...`) or the field, so one
//! hosted copy of the page (a static site) works with the bridge on each rig's PC. Also why
//! a connection failed: browsers hide a refused WebSocket upgrade's status from scripts, so
//! the page asks the bridge's `/probe` (readable from any origin) and explains from that.
//! Plain Rust, tested natively.

use serde::Deserialize;
use url::Url;

/// How many recently used bridges the page remembers.
pub const RECENT: usize = 5;

/// A bridge's WebSocket base (`ws://host:port` or `wss://host:port`, no path).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BridgeAddress {
    url: Url,
}

impl BridgeAddress {
    /// Parses what a user typed or the URL said: a `ws://` or `wss://` URL (a trailing `/ws`
    /// and any query are dropped; `http(s)://` is taken as the page the bridge serves).
    pub fn parse(input: &str) -> Result<Self, String> {
        let text = input.trim();
        let mut url = Url::parse(text)
            .map_err(|e| format!("bridge address `{text}` is not a URL ({e}); write it as ws://HOST:PORT"))?;
        let scheme = match url.scheme() {
            "ws" | "http" => "ws",
            "wss" | "https" => "wss",
            other => {
                return Err(format!(
                    "bridge address `{text}` is a {other}: URL; a bridge is reached at ws://HOST:PORT (or wss:// behind TLS)"
                ));
            }
        };
        if url.host_str().is_none_or(str::is_empty) {
            return Err(format!(
                "bridge address `{text}` names no host; write it as ws://HOST:PORT"
            ));
        }
        // `set_scheme` refuses special-to-special changes only where ports differ in kind;
        // ws/wss/http/https are all special, so this cannot fail for them.
        url.set_scheme(scheme)
            .map_err(|_| format!("bridge address `{text}`: cannot use {scheme}"))?;
        url.set_path("");
        url.set_query(None);
        url.set_fragment(None);
        Ok(Self { url })
    }

    /// The bridge that served a page at `origin` (`http://host:port`).
    pub fn of_page(origin: &str) -> Result<Self, String> {
        Self::parse(origin)
    }

    /// `ws://host:port`, as shown and remembered.
    pub fn as_str(&self) -> String {
        self.url.as_str().trim_end_matches('/').to_owned()
    }

    /// Whether the bridge is reached over TLS (`wss`).
    pub fn secure(&self) -> bool {
        self.url.scheme() == "wss"
    }

    /// The WebSocket URL with the token.
    pub fn socket_url(&self, token: &str) -> String {
        let mut u = self.url.clone();
        u.set_path("/ws");
        u.query_pairs_mut().append_pair("token", token);
        u.to_string()
    }

    /// The bridge's HTTP side (`http://host:port`), where `/probe` and recordings are.
    pub fn http_base(&self) -> String {
        let mut u = self.url.clone();
        let _ = u.set_scheme(if self.secure() { "https" } else { "http" });
        u.as_str().trim_end_matches('/').to_owned()
    }

    /// The URL of `/probe`.
    pub fn probe_url(&self) -> String {
        format!("{}/probe", self.http_base())
    }

    /// The download link of a run's recording (behind the token, like the WebSocket).
    pub fn recording_url(&self, recording_id: &str, token: &str) -> String {
        let mut u = Url::parse(&format!("{}/recordings/{recording_id}.npz", self.http_base()))
            .unwrap_or_else(|_| self.url.clone());
        u.query_pairs_mut().append_pair("token", token);
        u.to_string()
    }

    /// Whether the host is this computer or a private network's (where browsers apply their
    /// local-network-access rules to public pages).
    pub fn is_local(&self) -> bool {
        match self.url.host() {
            Some(url::Host::Ipv4(ip)) => ip.is_loopback() || ip.is_private() || ip.is_link_local(),
            Some(url::Host::Ipv6(ip)) => ip.is_loopback() || ip.is_unique_local() || ip.is_unicast_link_local(),
            Some(url::Host::Domain(d)) => d == "localhost" || d.ends_with(".local") || d.ends_with(".localhost"),
            None => false,
        }
    }
}

/// The bridge the page should use: `?bridge=` in its URL (an error names a bad one), else
/// `None` (the page then asks its own origin whether a bridge serves it).
pub fn from_search(search: &str) -> Option<Result<BridgeAddress, String>> {
    scr_core::query::param(search, "bridge")
        .filter(|v| !v.trim().is_empty())
        .map(|v| BridgeAddress::parse(&v))
}

/// Puts `addr` first in the recent list (no duplicates, at most [`RECENT`]).
pub fn remember(recent: &mut Vec<String>, addr: &BridgeAddress) {
    let a = addr.as_str();
    recent.retain(|r| r != &a);
    recent.insert(0, a);
    recent.truncate(RECENT);
}

/// The bridge's answer at `/probe`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
pub struct Probe {
    /// `scr-bridge`.
    pub bridge: String,
    /// The wire protocol version the bridge speaks (the page speaks `PROTOCOL_VERSION`).
    pub protocol_version: u32,
    /// Whether the asking page's Origin may open the WebSocket.
    pub origin_allowed: bool,
}

/// Why a WebSocket to `addr` from a page at `page_origin` failed, from what `/probe` said
/// (`Err` is why it could not be fetched) and whether a token was given.
/// Where a user finds the bridge's token.
pub const WHERE_THE_TOKEN_IS: &str = "scr-bridge prints the page's address with it at start (`open http://…/?token=…`) and keeps it on the lab PC in ~/.config/scr/bridge-token; paste it in the token field (or open that address)";

/// `href` with its `key` query parameter set to `value` (removed when `value` is empty), the
/// other parameters kept in order: the page's address after the user types a new token, so
/// that a bookmark or a reload carries it. `None` for an address that is not a URL.
pub fn with_param(href: &str, key: &str, value: &str) -> Option<String> {
    let mut url = Url::parse(href).ok()?;
    let kept: Vec<(String, String)> = url
        .query_pairs()
        .filter(|(k, _)| k != key)
        .map(|(k, v)| (k.into_owned(), v.into_owned()))
        .collect();
    if kept.is_empty() && value.is_empty() {
        url.set_query(None);
    } else {
        let mut q = url.query_pairs_mut();
        q.clear();
        for (k, v) in &kept {
            q.append_pair(k, v);
        }
        if !value.is_empty() {
            q.append_pair(key, value);
        }
    }
    Some(url.into())
}

pub fn diagnose(page_origin: &str, addr: &BridgeAddress, probe: Result<Probe, String>, token: &str) -> String {
    let here = page_origin;
    let at = addr.as_str();
    match probe {
        Err(why) => {
            let mut msg = format!(
                "no bridge answers at {at} ({why}): is scr-bridge running there and listening on an address this computer reaches (--listen)?"
            );
            let page_public = BridgeAddress::of_page(here).is_ok_and(|p| !p.is_local());
            if page_public && addr.is_local() {
                msg.push_str(&format!(" This page is on a public site and the bridge on a local address: the browser may block that (local network access); allow it in this site's permissions, or open the page the bridge serves ({}).", addr.http_base()));
            }
            msg
        }
        Ok(p) if p.bridge != "scr-bridge" => format!("{at} answers, but not as scr-bridge (`{}`)", p.bridge),
        Ok(p) if p.protocol_version != scr_core::protocol::PROTOCOL_VERSION => format!(
            "the bridge at {at} speaks protocol version {}, this page version {}: open the page it serves ({}) or update one of them",
            p.protocol_version,
            scr_core::protocol::PROTOCOL_VERSION,
            addr.http_base()
        ),
        Ok(p) if !p.origin_allowed => {
            format!("the bridge at {at} refuses pages from {here}: start it with --allow-origin {here}")
        }
        Ok(_) if token.trim().is_empty() => format!("the bridge at {at} needs its access token: {WHERE_THE_TOKEN_IS}"),
        Ok(_) => format!("the bridge at {at} refused the access token: {WHERE_THE_TOKEN_IS}"),
    }
}

/// Why the browser would not even open a WebSocket to `addr` from a page at `page_origin`
/// (mixed content: an https page may not open ws:// except to this computer), if it would not.
pub fn blocked(page_origin: &str, addr: &BridgeAddress) -> Option<String> {
    let page_secure = page_origin.starts_with("https://");
    let loopback = matches!(addr.url.host(), Some(url::Host::Ipv4(ip)) if ip.is_loopback())
        || matches!(addr.url.host(), Some(url::Host::Ipv6(ip)) if ip.is_loopback())
        || addr.url.host_str() == Some("localhost");
    (page_secure && !addr.secure() && !loopback).then(|| {
        format!(
            "this page is served over https, and browsers do not let it open ws:// to {} (mixed content): open the page the bridge serves ({}), or serve the page over http, or put the bridge behind TLS (wss://)",
            addr.as_str(),
            addr.http_base()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn probe(allowed: bool, version: u32) -> Result<Probe, String> {
        Ok(Probe {
            bridge: "scr-bridge".into(),
            protocol_version: version,
            origin_allowed: allowed,
        })
    }

    #[test]
    fn addresses_are_ws_urls_without_path() {
        let a = BridgeAddress::parse("ws://127.0.0.1:8080/ws?token=x").unwrap();
        assert_eq!(a.as_str(), "ws://127.0.0.1:8080");
        assert_eq!(a.socket_url("a b&c"), "ws://127.0.0.1:8080/ws?token=a+b%26c");
        assert_eq!(a.probe_url(), "http://127.0.0.1:8080/probe");
        assert_eq!(
            a.recording_url("r1", "t"),
            "http://127.0.0.1:8080/recordings/r1.npz?token=t"
        );
        let page = BridgeAddress::of_page("https://lab.example:8443").unwrap();
        assert_eq!(page.as_str(), "wss://lab.example:8443");
        assert_eq!(page.http_base(), "https://lab.example:8443");
        assert_eq!(BridgeAddress::of_page("http://127.0.0.1:8080").unwrap(), a);
    }

    #[test]
    fn bad_addresses_say_what_is_wrong() {
        for (input, says) in [
            ("127.0.0.1:8080", "URL"),
            ("ftp://lab:21", "ftp: URL"),
            ("not a url", "not a URL"),
            ("file:///tmp/x", "file: URL"),
        ] {
            let e = BridgeAddress::parse(input).unwrap_err();
            assert!(e.contains(says) && e.contains("ws://HOST:PORT"), "{input}: {e}");
        }
        assert!(
            matches!(from_search("?bridge=http%3A%2F%2F10.0.0.2%3A8080"), Some(Ok(a)) if a.as_str() == "ws://10.0.0.2:8080")
        );
        assert!(matches!(from_search("?bridge=tcp://x"), Some(Err(_))));
        assert!(from_search("?token=x").is_none());
    }

    #[test]
    fn recent_bridges_are_unique_newest_first_and_bounded() {
        let mut recent = Vec::new();
        for i in 0..7 {
            remember(
                &mut recent,
                &BridgeAddress::parse(&format!("ws://10.0.0.{i}:8080")).unwrap(),
            );
        }
        remember(&mut recent, &BridgeAddress::parse("ws://10.0.0.4:8080").unwrap());
        assert_eq!(recent.len(), RECENT);
        assert_eq!(recent[0], "ws://10.0.0.4:8080");
        assert_eq!(recent.iter().filter(|r| *r == "ws://10.0.0.4:8080").count(), 1);
        assert_eq!(recent[1], "ws://10.0.0.6:8080");
    }

    #[test]
    fn failures_are_explained_by_what_the_probe_said() {
        let a = BridgeAddress::parse("ws://127.0.0.1:8080").unwrap();
        let site = "http://127.0.0.1:9000";
        let v = scr_core::protocol::PROTOCOL_VERSION;
        assert!(diagnose(site, &a, probe(false, v), "t").contains("--allow-origin http://127.0.0.1:9000"));
        assert!(diagnose(site, &a, probe(true, v), "t").contains("refused the access token"));
        assert!(diagnose(site, &a, probe(true, v), "").contains("needs its access token"));
        assert!(diagnose(site, &a, probe(true, v + 1), "t").contains(&format!("protocol version {}", v + 1)));
        assert!(diagnose(site, &a, Err("Failed to fetch".into()), "t").contains("no bridge answers"));
        let public = diagnose("https://group.github.io", &a, Err("Failed to fetch".into()), "t");
        assert!(public.contains("local network access"), "{public}");
    }

    #[test]
    fn mixed_content_is_named_before_the_browser_refuses() {
        let lan = BridgeAddress::parse("ws://192.168.1.20:8080").unwrap();
        assert!(
            blocked("https://group.github.io", &lan)
                .unwrap()
                .contains("mixed content")
        );
        assert!(blocked("http://group.example", &lan).is_none());
        let local = BridgeAddress::parse("ws://127.0.0.1:8080").unwrap();
        assert!(blocked("https://group.github.io", &local).is_none());
        let tls = BridgeAddress::parse("wss://192.168.1.20:8443").unwrap();
        assert!(blocked("https://group.github.io", &tls).is_none());
    }

    #[test]
    fn a_typed_token_goes_into_the_address_and_the_rest_stays() {
        assert_eq!(
            with_param("http://127.0.0.1:8080/?models=all&token=old", "token", "new1234").as_deref(),
            Some("http://127.0.0.1:8080/?models=all&token=new1234")
        );
        assert_eq!(
            with_param("http://127.0.0.1:8080/", "token", "abc").as_deref(),
            Some("http://127.0.0.1:8080/?token=abc")
        );
        assert_eq!(
            with_param("http://127.0.0.1:8080/?token=old", "token", "").as_deref(),
            Some("http://127.0.0.1:8080/")
        );
        assert_eq!(with_param("not a url", "token", "x"), None);
        let a = BridgeAddress::parse("ws://127.0.0.1:8080").unwrap();
        let probe = Probe {
            bridge: "scr-bridge".into(),
            origin_allowed: true,
            protocol_version: scr_core::protocol::PROTOCOL_VERSION,
        };
        let said = diagnose("http://127.0.0.1:8080", &a, Ok(probe), "");
        assert!(
            said.contains("needs its access token") && said.contains("~/.config/scr/bridge-token"),
            "{said}"
        );
    }
}
