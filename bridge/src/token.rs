//! The bridge's access token, kept across restarts: generated once, stored in the user's
//! config dir (`~/.config/scr/bridge-token` on Linux) readable by the user alone, so that a
//! page bookmarked with its token keeps working after the bridge restarts. `--new-token`
//! rotates it (every page with the old one is refused from then on).

use std::io::Write;
use std::path::{Path, PathBuf};

/// The shortest token accepted from a file or a flag: a shorter one is guessed by any page on
/// the machine.
pub const MIN_TOKEN_CHARS: usize = 16;

/// Why the token file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    /// Reading, creating or writing the file failed.
    #[error("token file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// The file holds no usable token.
    #[error(
        "token file {path} holds no usable token ({why}): delete it, or start the bridge once with --new-token to write a fresh one"
    )]
    Bad {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
    /// Others may read the file.
    #[error(
        "token file {path} is readable by other users (mode {mode:o}): anyone who reads it controls the rig; run `chmod 600 {path}`"
    )]
    Exposed {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// No config dir is known (no `$HOME`).
    #[error("no config directory for the token file (is $HOME set?): give one with --token-file")]
    NoConfigDir,
}

/// Where the token lives unless `--token-file` says: `<config dir>/scr/bridge-token`.
pub fn default_path() -> Result<PathBuf, TokenError> {
    dirs::config_dir()
        .map(|d| d.join("scr").join("bridge-token"))
        .ok_or(TokenError::NoConfigDir)
}

/// The stored token, or a new one written there when there is none (or `rotate` asks for a
/// new one). Also says whether it was just made.
pub fn load_or_create(path: &Path, rotate: bool) -> Result<(String, bool), TokenError> {
    let io = |source| TokenError::Io {
        path: path.to_owned(),
        source,
    };
    if !rotate {
        match std::fs::read_to_string(path) {
            Ok(text) => return check(path, &text).map(|t| (t, false)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io(e)),
        }
    }
    let token = crate::config::new_token();
    write_private(path, &token).map_err(io)?;
    Ok((token, true))
}

/// The token of a file's text, refused when others can read the file or it is too short.
fn check(path: &Path, text: &str) -> Result<String, TokenError> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path)
            .map_err(|source| TokenError::Io {
                path: path.to_owned(),
                source,
            })?
            .permissions()
            .mode()
            & 0o777;
        if mode & 0o077 != 0 {
            return Err(TokenError::Exposed {
                path: path.to_owned(),
                mode,
            });
        }
    }
    let token = text.trim();
    let bad = |why: String| TokenError::Bad {
        path: path.to_owned(),
        why,
    };
    if token.chars().count() < MIN_TOKEN_CHARS {
        return Err(bad(format!(
            "{} characters, at least {MIN_TOKEN_CHARS} needed",
            token.chars().count()
        )));
    }
    if !token.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(bad("only letters, digits, `-` and `_` belong in a token".into()));
    }
    Ok(token.to_owned())
}

/// Writes `token` to `path` atomically (a temporary file, then a rename), readable by the
/// user alone from the moment it exists.
fn write_private(path: &Path, token: &str) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let mut open = std::fs::OpenOptions::new();
    open.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        open.mode(0o600);
    }
    let written = open.open(&tmp).and_then(|mut f| {
        f.write_all(format!("{token}\n").as_bytes())?;
        f.sync_all()
    });
    if let Err(e) = written.and_then(|()| std::fs::rename(&tmp, path)) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_is_made_once_kept_private_and_rotated_on_request() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scr").join("bridge-token");
        let (first, made) = load_or_create(&path, false).unwrap();
        assert!(made && first.len() >= MIN_TOKEN_CHARS);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o600, "readable by the user alone");
        }
        assert_eq!(
            load_or_create(&path, false).unwrap(),
            (first.clone(), false),
            "kept across restarts"
        );
        let (rotated, made) = load_or_create(&path, true).unwrap();
        assert!(made && rotated != first);
        assert_eq!(load_or_create(&path, false).unwrap().0, rotated);
        assert_eq!(
            std::fs::read_dir(path.parent().unwrap()).unwrap().count(),
            1,
            "no temporary file left"
        );
    }

    #[cfg(unix)]
    #[test]
    fn an_exposed_or_bad_token_file_is_refused_by_name() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bridge-token");
        std::fs::write(&path, "0123456789abcdef0123\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = load_or_create(&path, false).unwrap_err().to_string();
        assert!(
            e.contains("readable by other users (mode 644)") && e.contains("chmod 600"),
            "{e}"
        );
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(load_or_create(&path, false).unwrap().0, "0123456789abcdef0123");
        std::fs::write(&path, "short\n").unwrap();
        let e = load_or_create(&path, false).unwrap_err().to_string();
        assert!(
            e.contains("5 characters, at least 16") && e.contains("--new-token"),
            "{e}"
        );
        std::fs::write(&path, "0123456789abcdef 0123\n").unwrap();
        assert!(
            load_or_create(&path, false)
                .unwrap_err()
                .to_string()
                .contains("only letters")
        );
    }
}
