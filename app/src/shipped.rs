//! Which shipped models a visit loads. The six together are 7.7 MB of weights that hardly
//! compress (trained f32), more than the app itself gzip-encoded, so a first visit loads the
//! paper's two best (the VON and Koopman+ABCD, 2 MB) and the others on a click; the page then
//! remembers what the user loaded, and `?models=all` or `?models=von,mlp` asks for a set.
//! Plain Rust, tested natively.

/// The shipped models, in display order: the six main presets.
pub const SHIPPED: &[&str] = scr_core::model::PRESETS.split_at(6).0;

/// The authors' published real-robot checkpoints (RGB 32x32, 60 Hz, 4 input delays),
/// converted with `scr import-torch` and shipped in `models/real/`: loaded on a click or by
/// name in `?models=`, never by `all` (that is the six trained here).
pub const REAL: &[&str] = &["ral_koopman_abcd", "ral_koopman", "ral_oscillator"];

/// Where shipped model `name` is, next to the page.
pub fn path_of(name: &str) -> String {
    if REAL.contains(&name) {
        format!("models/real/{name}.scrmodel")
    } else {
        format!("models/{name}.scrmodel")
    }
}

/// What a first visit loads.
pub const FIRST_VISIT: &[&str] = &["von", "koopman_abcd"];

/// Where the loaded set is remembered in browser storage.
pub const STORAGE_KEY: &str = "scr.models";

/// The shipped models to load, in display order: `?models=` (`all`, or names separated by
/// commas; unknown names are returned as errors), else the remembered set, else
/// [`FIRST_VISIT`].
pub fn to_load(search: &str, remembered: Option<Vec<String>>) -> (Vec<String>, Vec<String>) {
    let asked: Option<Vec<String>> = scr_core::query::param(search, "models").map(|v| {
        if v.trim() == "all" {
            SHIPPED.iter().map(|s| s.to_string()).collect()
        } else {
            v.split(',')
                .map(|s| s.trim().to_owned())
                .filter(|s| !s.is_empty())
                .collect()
        }
    });
    let from_url = asked.is_some();
    let wanted = asked
        .or_else(|| remembered.filter(|r| !r.is_empty()))
        .unwrap_or_else(|| FIRST_VISIT.iter().map(|s| s.to_string()).collect());
    let known = |w: &str| SHIPPED.contains(&w) || REAL.contains(&w);
    let unknown = if from_url {
        wanted.iter().filter(|w| !known(w)).cloned().collect()
    } else {
        Vec::new()
    };
    let load = SHIPPED
        .iter()
        .chain(REAL)
        .filter(|s| wanted.iter().any(|w| w == *s))
        .map(|s| s.to_string())
        .collect();
    (load, unknown)
}

/// The message for a shipped model that could not be fetched: a site without its `models/`
/// folder is named as such (every fetch a 404), anything else as it came.
pub fn fetch_failure(errors: &[String], tried: usize) -> String {
    if tried > 0 && errors.len() == tried && errors.iter().all(|e| e.contains("HTTP 404")) {
        format!(
            "this site has no models/ folder next to the page ({}): copy static/models/*.scrmodel there (app/build.sh --site does), or load a model file below",
            errors.first().map(String::as_str).unwrap_or("")
        )
    } else if errors.iter().any(|e| e.contains(crate::fetch::NETWORK_FAILED)) {
        format!(
            "not loaded: {}. The server does not answer, or this browser is offline and did not keep these models: reconnect and reload, or load a model from a file",
            errors.join("; ")
        )
    } else {
        format!("not loaded: {}", errors.join("; "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn a_first_visit_loads_two_and_the_url_or_memory_decides_otherwise() {
        assert_eq!(to_load("", None).0, names(&["koopman_abcd", "von"]));
        assert_eq!(to_load("?models=all", None).0.len(), 6);
        assert_eq!(
            to_load("?models=mlp,von", Some(names(&["koopman"]))).0,
            names(&["mlp", "von"])
        );
        assert_eq!(
            to_load("?token=x", Some(names(&["koopman", "von"]))).0,
            names(&["koopman", "von"])
        );
        assert_eq!(to_load("", Some(Vec::new())).0, names(&["koopman_abcd", "von"]));
        let (load, unknown) = to_load("?models=von,vonn", None);
        assert_eq!((load, unknown), (names(&["von"]), names(&["vonn"])));
        // The authors' models by name, never by `all`; they live in models/real/.
        assert_eq!(
            to_load("?models=ral_koopman_abcd,von", None).0,
            names(&["von", "ral_koopman_abcd"])
        );
        assert!(!to_load("?models=all", None).0.iter().any(|m| m.starts_with("ral_")));
        assert_eq!(path_of("ral_koopman"), "models/real/ral_koopman.scrmodel");
        assert_eq!(path_of("von"), "models/von.scrmodel");
    }

    #[test]
    fn a_site_without_models_is_named() {
        let all404 = names(&[
            "models/von.scrmodel: HTTP 404",
            "models/koopman_abcd.scrmodel: HTTP 404",
        ]);
        assert!(fetch_failure(&all404, 2).contains("no models/ folder"));
        let one = names(&["models/von.scrmodel: HTTP 503"]);
        assert_eq!(fetch_failure(&one, 2), "not loaded: models/von.scrmodel: HTTP 503");
        // Offline without a kept copy: a sentence that says what to do.
        let offline = names(&["models/mlp.scrmodel: the network request failed (Failed to fetch)"]);
        let said = fetch_failure(&offline, 1);
        assert!(
            said.contains("offline") && said.contains("load a model from a file"),
            "{said}"
        );
    }
}
