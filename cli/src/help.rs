//! Help texts written from the code's own defaults, so that `--help` cannot go stale.

/// The long help of a settings-file flag: `intro`, then `defaults` written as the TOML file
/// that sets each field to its default.
pub fn settings_help<T: serde::Serialize>(intro: &str, defaults: &T) -> String {
    let file = toml::to_string(defaults).unwrap_or_else(|e| format!("(the defaults could not be written: {e})\n"));
    format!("{intro} The defaults, as a file:\n\n{file}")
}

#[cfg(test)]
mod tests {
    /// The help's defaults are a settings file that reads back as the defaults (infinity
    /// included, which JSON could not write).
    #[test]
    fn the_tracker_help_lists_the_defaults_as_a_file() {
        let help = crate::evaluate::tracker_help();
        let file = help.split("as a file:").nth(1).expect("the defaults section");
        let read: scr_core::control::mpc::TrackerConfig = toml::from_str(file).expect("TOML");
        assert_eq!(read, scr_core::control::mpc::TrackerConfig::default());
        assert!(
            file.contains("every = 5") && file.contains("still_speed = inf"),
            "{file}"
        );
    }

    #[test]
    fn the_stabilize_help_lists_the_defaults_as_a_file() {
        let help = crate::stabilize::config_help();
        let file = help.split("as a file:").nth(1).expect("the defaults section");
        let read: scr_core::train::stabilize::StabilizeConfig = toml::from_str(file).expect("TOML");
        assert_eq!(read, scr_core::train::stabilize::StabilizeConfig::default());
    }
}
