//! Loading TOML files into typed, checked structs. An error names the file, the key and the
//! problem; unknown keys are errors (every section denies them).

use serde::de::DeserializeOwned;
use shared_types::config::{CheckConfig, ConfigError};
use std::path::{Path, PathBuf};

/// Why a configuration or scenario file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigLoadError {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML, or a key is unknown, missing or of the wrong type.
    #[error("{}:{line}: {key}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// Line of the problem (1-based), 0 when unknown.
        line: usize,
        /// Dotted path of the key, or `.` for the whole file.
        key: String,
        /// What the parser said.
        message: String,
    },
    /// A value parsed but is wrong (NaN, out of range, not a rotation...).
    #[error("{}: {source}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The key and the problem.
        source: ConfigError,
    },
}

impl ConfigLoadError {
    /// The dotted key the error is about, when there is one.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigLoadError::Read { .. } => None,
            ConfigLoadError::Parse { key, .. } => Some(key),
            ConfigLoadError::Invalid { source, .. } => Some(&source.key),
        }
    }
}

/// Reads, parses and checks a file.
pub fn load<T: DeserializeOwned + CheckConfig>(path: &Path) -> Result<T, ConfigLoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigLoadError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
}

/// Parses and checks text that came from `path` (used in messages only).
pub fn parse<T: DeserializeOwned + CheckConfig>(
    text: &str,
    path: &Path,
) -> Result<T, ConfigLoadError> {
    let parse_error = |line: usize, key: String, message: &str| ConfigLoadError::Parse {
        path: path.to_path_buf(),
        line,
        key,
        message: message.to_string(),
    };
    let line_of = |span: Option<std::ops::Range<usize>>| {
        span.map_or(0, |s| {
            text[..s.start.min(text.len())].matches('\n').count() + 1
        })
    };
    let deserializer = toml::Deserializer::parse(text)
        .map_err(|e| parse_error(line_of(e.span()), ".".into(), e.message()))?;
    let value: T = serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        parse_error(line_of(inner.span()), key, inner.message())
    })?;
    value.check("").map_err(|source| ConfigLoadError::Invalid {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Section {
        gain: f64,
    }
    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        control: Section,
    }
    impl CheckConfig for File {
        fn check(&self, _key: &str) -> Result<(), ConfigError> {
            shared_types::config::check_number("control.gain", self.control.gain, 0.0, 10.0)
        }
    }

    fn parse_file(text: &str) -> Result<File, ConfigLoadError> {
        parse(text, Path::new("cell.toml"))
    }

    #[test]
    fn a_good_file_loads() {
        assert_eq!(
            parse_file("[control]\ngain = 2.0\n").unwrap().control.gain,
            2.0
        );
    }

    #[test]
    fn an_unknown_key_is_named_with_its_line() {
        let e = parse_file("[control]\ngain = 2.0\nbogus = 1\n").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("bogus"), "{msg}");
        assert!(msg.starts_with("cell.toml:3:"), "{msg}");
    }

    #[test]
    fn a_wrong_type_names_the_key() {
        let e = parse_file("[control]\ngain = \"high\"\n").unwrap_err();
        assert_eq!(e.key(), Some("control.gain"), "{e}");
    }

    #[test]
    fn a_nan_is_rejected_by_the_check() {
        let e = parse_file("[control]\ngain = nan\n").unwrap_err();
        assert!(matches!(e, ConfigLoadError::Invalid { .. }), "{e}");
        assert_eq!(e.key(), Some("control.gain"));
    }

    #[test]
    fn broken_toml_and_missing_files_are_reported() {
        assert!(matches!(
            parse_file("[control\n"),
            Err(ConfigLoadError::Parse { .. })
        ));
        let e = load::<File>(Path::new("/nonexistent/cell.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/cell.toml"), "{e}");
    }
}
