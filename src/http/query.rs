//! Query-string parsing shared by the handlers: pairs without repeats, only known keys,
//! and one parameter at a time with an error that names it.

use std::collections::HashMap;

use glam::DVec3;

use super::error::ApiError;

/// Parses the query string into key/value pairs, rejecting repeated keys.
pub fn query_pairs(raw: Option<&str>) -> Result<HashMap<String, String>, ApiError> {
    let mut out = HashMap::new();
    let Some(raw) = raw else { return Ok(out) };
    let pairs: Vec<(String, String)> = serde_urlencoded::from_str(raw)
        .map_err(|e| ApiError::bad_request(format!("unreadable query string: {e}")))?;
    for (k, v) in pairs {
        if out.insert(k.clone(), v).is_some() {
            return Err(ApiError::bad_request(format!(
                "query parameter '{k}' given twice"
            )));
        }
    }
    Ok(out)
}

/// The names of a documented query (an [`utoipa::IntoParams`] type's parameters), so that
/// the parser accepts exactly what the OpenAPI document lists.
pub fn known_names(params: Vec<utoipa::openapi::path::Parameter>) -> Vec<String> {
    params.into_iter().map(|p| p.name).collect()
}

/// Rejects query parameters outside `known`.
pub fn only_known(q: &HashMap<String, String>, known: &[String]) -> Result<(), ApiError> {
    let mut unknown: Vec<&str> = q
        .keys()
        .map(String::as_str)
        .filter(|k| !known.iter().any(|n| n == k))
        .collect();
    unknown.sort_unstable();
    match unknown.first() {
        None => Ok(()),
        Some(k) => Err(ApiError::bad_request(format!(
            "unknown query parameter '{k}' (known: {})",
            known.join(", ")
        ))),
    }
}

/// Parses query parameter `key` with `parse`, naming it in the error.
pub fn parse_param<T>(
    q: &HashMap<String, String>,
    key: &str,
    parse: impl FnOnce(&str) -> Option<T>,
    expected: &str,
) -> Result<Option<T>, ApiError> {
    match q.get(key) {
        None => Ok(None),
        Some(v) => parse(v.trim()).map(Some).ok_or_else(|| {
            ApiError::bad_request(format!("query parameter {key}='{v}': expected {expected}"))
        }),
    }
}

/// A finite positive number.
pub fn finite_positive(s: &str) -> Option<f64> {
    s.parse::<f64>().ok().filter(|x| x.is_finite() && *x > 0.0)
}

/// Three finite numbers `x,y,z`.
pub fn vec3(s: &str) -> Option<DVec3> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().ok())
        .collect::<Option<_>>()?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Some(DVec3::new(*x, *y, *z)),
        _ => None,
    }
}
