//! Credentials, region and endpoint of a store, as the standard tools take
//! them: the AWS shared files (`~/.aws/credentials`, `~/.aws/config`, the
//! profile of `AWS_PROFILE`), then the environment (`AWS_*`, which wins);
//! GCS and Azure from their environment (`GOOGLE_*`, `AZURE_*`).

use std::collections::BTreeMap;
use std::path::PathBuf;

/// The settings key of the client's attempts per request, retries
/// included (`max_attempts` in `~/.aws/config`, `AWS_MAX_ATTEMPTS`, or a
/// bucket's settings).
pub const MAX_ATTEMPTS: &str = "max_attempts";

/// One profile's keys from an INI file of the AWS CLI's: `[name]` (the
/// credentials file) or `[profile name]` / `[default]` (the config file).
fn profile_keys(text: &str, profile: &str, config_style: bool) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut inside = false;
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if let Some(section) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            let section = section.trim();
            let name = if config_style && section != "default" {
                section.strip_prefix("profile ").map(str::trim)
            } else {
                Some(section)
            };
            inside = name == Some(profile);
            continue;
        }
        if inside {
            if let Some((k, v)) = line.split_once('=') {
                out.insert(k.trim().to_ascii_lowercase(), v.trim().to_owned());
            }
        }
    }
    out
}

fn home() -> Option<PathBuf> {
    std::env::var_os("HOME").filter(|h| !h.is_empty()).map(PathBuf::from)
}

/// The S3 settings from the shared files and the environment, as
/// `object_store` config keys (`aws_…`), the environment winning.
pub(crate) fn s3_settings() -> BTreeMap<String, String> {
    let profile = std::env::var("AWS_PROFILE").unwrap_or_else(|_| "default".to_owned());
    let mut out = BTreeMap::new();
    let files = [
        (
            std::env::var_os("AWS_CONFIG_FILE").map(PathBuf::from).or_else(|| home().map(|h| h.join(".aws/config"))),
            true,
        ),
        (
            std::env::var_os("AWS_SHARED_CREDENTIALS_FILE")
                .map(PathBuf::from)
                .or_else(|| home().map(|h| h.join(".aws/credentials"))),
            false,
        ),
    ];
    for (path, config_style) in files {
        let Some(text) = path.and_then(|p| std::fs::read_to_string(p).ok()) else { continue };
        for (k, v) in profile_keys(&text, &profile, config_style) {
            let key = match k.as_str() {
                "aws_access_key_id" | "aws_secret_access_key" | "aws_session_token" => k,
                "region" => "aws_region".to_owned(),
                "endpoint_url" => "aws_endpoint_url".to_owned(),
                "max_attempts" => MAX_ATTEMPTS.to_owned(),
                _ => continue,
            };
            out.insert(key, v);
        }
    }
    for (k, v) in std::env::vars() {
        if k.starts_with("AWS_")
            && !matches!(k.as_str(), "AWS_PROFILE" | "AWS_CONFIG_FILE" | "AWS_SHARED_CREDENTIALS_FILE")
        {
            let key = if k == "AWS_MAX_ATTEMPTS" { MAX_ATTEMPTS.to_owned() } else { k.to_ascii_lowercase() };
            out.insert(key, v);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::profile_keys;

    #[test]
    fn profiles_are_read_from_both_file_styles() {
        let creds = "[default]\naws_access_key_id = A\n[lab]\naws_access_key_id=B\naws_secret_access_key = S\n";
        assert_eq!(profile_keys(creds, "lab", false).get("aws_access_key_id").map(String::as_str), Some("B"));
        assert_eq!(profile_keys(creds, "default", false).get("aws_access_key_id").map(String::as_str), Some("A"));
        let config =
            "[default]\nregion = eu-west-1\n[profile lab]\n# a comment\nendpoint_url = http://127.0.0.1:3900\n";
        let lab = profile_keys(config, "lab", true);
        assert_eq!(lab.get("endpoint_url").map(String::as_str), Some("http://127.0.0.1:3900"));
        assert!(!lab.contains_key("region"));
        assert_eq!(profile_keys(config, "default", true).get("region").map(String::as_str), Some("eu-west-1"));
        assert!(profile_keys(config, "nobody", true).is_empty());
    }
}
