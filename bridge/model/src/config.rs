//! The one error of every configuration file (rig, gains, PDO mapping): which file, which field,
//! and why; nothing starts on a file that has one.

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: field `{field}`: {reason}")]
    Invalid { file: String, field: String, reason: String },
}

impl ConfigError {
    /// Reads a file, or says which one could not be read.
    pub fn read(path: &std::path::Path) -> Result<String, ConfigError> {
        std::fs::read_to_string(path).map_err(|source| ConfigError::Io { file: path.display().to_string(), source })
    }

    /// Parses TOML into `T` (unknown keys rejected where `T` says so), naming the file.
    pub fn parse<T: serde::de::DeserializeOwned>(text: &str, file: &str) -> Result<T, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse { file: file.to_string(), message: e.to_string() })
    }
}

/// For property tests of the loaders: `text` with the value of its `line`-th line replaced (a line
/// without `=` is left alone).
#[doc(hidden)]
pub fn with_one_value_replaced(text: &str, line: usize, value: &str) -> String {
    let lines: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| match l.split_once('=') {
            Some((k, _)) if i == line => format!("{k}= {value}"),
            _ => l.to_string(),
        })
        .collect();
    lines.join("\n")
}
