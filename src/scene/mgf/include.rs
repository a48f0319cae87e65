//! Include paths (MGF-NOTES §4 *General*): resolution relative to the including file's
//! folder, normalisation inside the source root, and the names diagnostics use.
//!
//! Every path the reader hands to a [`super::FileSource`] is relative to the source root,
//! `/`-separated and normalised: no empty, `.` or `..` components. An include path that is
//! absolute (`/x`, `\x`), starts with a drive letter (`c:`), contains a backslash, or climbs
//! above the source root with `..` is rejected.

/// Splits `path` into its components, dropping empty and `.` ones and applying `..` to
/// `base` (the components of the folder it is relative to).
///
/// # Errors
/// A message when the path is absolute, has a drive letter or a backslash, or climbs above
/// the root.
fn join(base: &[&str], path: &str) -> Result<Vec<String>, String> {
    if path.is_empty() {
        return Err("empty path".into());
    }
    if path.starts_with('/') {
        return Err(format!("absolute path '{path}' is not allowed"));
    }
    if path.contains('\\') {
        return Err(format!(
            "path '{path}' contains a backslash (MGF paths use '/' and must be relative)"
        ));
    }
    let b = path.as_bytes();
    if b.len() >= 2 && b[0].is_ascii_alphabetic() && b[1] == b':' {
        return Err(format!("path '{path}' with a drive letter is not allowed"));
    }
    let mut out: Vec<String> = base.iter().map(|s| s.to_string()).collect();
    for part in path.split('/') {
        match part {
            "" | "." => {}
            ".." => {
                if out.pop().is_none() {
                    return Err(format!("path '{path}' escapes the scene root"));
                }
            }
            p => out.push(p.to_string()),
        }
    }
    if out.is_empty() {
        return Err(format!("path '{path}' names a folder, not a file"));
    }
    Ok(out)
}

/// The folder components of a normalised file path.
fn folder(path: &str) -> Vec<&str> {
    let mut parts: Vec<&str> = path.split('/').collect();
    parts.pop();
    parts
}

/// Normalises the main file's path (relative to the source root).
///
/// # Errors
/// As for includes: absolute, drive letter, backslash, or escaping the root.
pub fn normalise_main(main: &str) -> Result<String, String> {
    join(&[], main).map(|v| v.join("/"))
}

/// Resolves include `target`, written in the file at normalised path `including`.
///
/// # Errors
/// A message when the target is absolute, has a drive letter or a backslash, or climbs
/// above the source root.
pub fn resolve(including: &str, target: &str) -> Result<String, String> {
    join(&folder(including), target).map(|v| v.join("/"))
}

/// The name diagnostics use for the file at normalised `path`: relative to the main file's
/// folder, e.g. `hosp.mgf`, `chair.mgf` or `../Materials/dupont.mgf`.
pub fn display_name(main: &str, path: &str) -> String {
    let from = folder(main);
    let to: Vec<&str> = path.split('/').collect();
    let common = from
        .iter()
        .zip(to.iter())
        .take_while(|(a, b)| a == b)
        .count();
    // Guard: the last component of `to` is the file name, never part of the common prefix
    // unless a folder has the file's name; keep at least the file name.
    let common = common.min(to.len().saturating_sub(1));
    let mut parts: Vec<&str> = vec![".."; from.len() - common];
    parts.extend_from_slice(&to[common..]);
    parts.join("/")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn includes_resolve_against_the_including_folder() {
        assert_eq!(
            resolve("hospital/hosp.mgf", "./../Materials/dupont.mgf").unwrap(),
            "Materials/dupont.mgf"
        );
        assert_eq!(resolve("a.mgf", "./b//c.mgf").unwrap(), "b/c.mgf");
        assert!(
            resolve("a.mgf", "../b.mgf")
                .unwrap_err()
                .contains("escapes")
        );
        assert!(
            resolve("a.mgf", "/etc/passwd")
                .unwrap_err()
                .contains("absolute")
        );
        assert!(resolve("a.mgf", "C:/x.mgf").unwrap_err().contains("drive"));
        assert!(
            resolve("a.mgf", "..\\x.mgf")
                .unwrap_err()
                .contains("backslash")
        );
        assert!(normalise_main("./x/../y.mgf").unwrap() == "y.mgf");
    }

    #[test]
    fn display_names_are_relative_to_the_main_folder() {
        assert_eq!(
            display_name("hospital/hosp.mgf", "hospital/hosp.mgf"),
            "hosp.mgf"
        );
        assert_eq!(
            display_name("hospital/hosp.mgf", "Materials/dupont.mgf"),
            "../Materials/dupont.mgf"
        );
        assert_eq!(display_name("hosp.mgf", "sub/x.mgf"), "sub/x.mgf");
        assert_eq!(display_name("a/b/m.mgf", "a/c/x.mgf"), "../c/x.mgf");
    }
}
