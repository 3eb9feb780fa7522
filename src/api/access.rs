//! Who may call what. Two roles: grounding (`/ground`, `/ws`, reading `/captures`) and
//! administration (writing and deleting captures, `/finetune`, `/model/reload`,
//! `/model/rollback`, and a stream's `capture` messages). `ZSG_API_KEY` guards the first,
//! `ZSG_ADMIN_KEY` the second (and opens the first too: an operator may ground). A server that
//! listens beyond loopback with no admin key turns administration off, so that whoever reaches
//! its port cannot swap its model or keep it training; on loopback, without keys, everything
//! stays open for one person at their desk.

use axum::http::{header, HeaderMap};

use super::error::ApiError;

/// The two roles a route asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Role {
    /// Grounding, streaming, reading captures.
    Grounding,
    /// Changing what the server serves or holds.
    Administration,
}

/// How administration is guarded, as `/info` says it (the page's teaching panel reads it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Administration {
    /// `ZSG_ADMIN_KEY` is set: its bearer may administer.
    Key,
    /// Loopback and no admin key: whoever may ground may administer.
    Open,
    /// Beyond loopback and no admin key: nobody may.
    Off,
}

/// The keys and where the server listens: everything a role check needs.
#[derive(Clone, Debug)]
pub(crate) struct Access {
    /// `ZSG_API_KEY`: the bearer token of grounding (None: grounding is open).
    grounding_key: Option<String>,
    /// `ZSG_ADMIN_KEY`: the bearer token of administration.
    admin_key: Option<String>,
    /// The server listens on an address beyond loopback, where others may reach it.
    exposed: bool,
}

impl Access {
    /// Keys as configured (empty strings count as unset) for a server listening beyond
    /// loopback when `exposed`.
    pub(crate) fn new(grounding_key: Option<String>, admin_key: Option<String>, exposed: bool) -> Self {
        let set = |k: Option<String>| k.filter(|k| !k.is_empty());
        Self { grounding_key: set(grounding_key), admin_key: set(admin_key), exposed }
    }

    /// How administration is guarded.
    pub(crate) fn administration(&self) -> Administration {
        match (&self.admin_key, self.exposed) {
            (Some(_), _) => Administration::Key,
            (None, false) => Administration::Open,
            (None, true) => Administration::Off,
        }
    }

    /// Whether a request with these headers may act in `role`: 401 for a missing or wrong key,
    /// 403 for a key (or a server) that does not allow administration.
    pub(crate) fn check(&self, role: Role, headers: &HeaderMap) -> Result<(), ApiError> {
        let token = bearer(headers);
        let is = |key: &Option<String>| key.as_ref().zip(token.as_ref()).is_some_and(|(k, t)| constant_time_eq(t.as_bytes(), k.as_bytes()));
        let may_ground = self.grounding_key.is_none() || is(&self.grounding_key) || is(&self.admin_key);
        match (role, self.administration()) {
            (_, Administration::Key) if is(&self.admin_key) => Ok(()),
            (Role::Grounding, _) | (Role::Administration, Administration::Open) if may_ground => Ok(()),
            (Role::Grounding, _) | (Role::Administration, Administration::Open) => Err(ApiError::Unauthorized),
            (Role::Administration, Administration::Off) => Err(ApiError::AdministrationOff),
            // The grounding key: known, but not an operator's.
            (Role::Administration, Administration::Key) if is(&self.grounding_key) => Err(ApiError::NotAdministrator),
            (Role::Administration, Administration::Key) => Err(ApiError::Unauthorized),
        }
    }
}

/// The bearer token of a request: the `Authorization: Bearer` header's, or (browsers cannot set
/// headers on a WebSocket) a `bearer.<key>` subprotocol offered beside "zsg".
fn bearer(headers: &HeaderMap) -> Option<String> {
    // The scheme's name is case-insensitive (RFC 9110, section 11.1).
    let header =
        headers.get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(|v| v.split_once(' ')).filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer")).map(|(_, t)| t.trim().to_string());
    let offered = || headers.get(header::SEC_WEBSOCKET_PROTOCOL).and_then(|v| v.to_str().ok()).and_then(|v| v.split(',').map(str::trim).find_map(|p| p.strip_prefix("bearer.")).map(str::to_string));
    header.or_else(offered)
}

/// Equality whose time does not depend on where the bytes first differ.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn with(token: Option<&str>) -> HeaderMap {
        let mut h = HeaderMap::new();
        if let Some(t) = token {
            h.insert(header::AUTHORIZATION, HeaderValue::from_str(&format!("Bearer {t}")).unwrap());
        }
        h
    }

    fn kind(r: Result<(), ApiError>) -> &'static str {
        match r {
            Ok(()) => "ok",
            Err(ApiError::Unauthorized) => "401",
            Err(ApiError::NotAdministrator) => "403 not administrator",
            Err(ApiError::AdministrationOff) => "403 off",
            Err(_) => "other",
        }
    }

    #[test]
    fn each_role_opens_with_its_key_and_the_admin_key_opens_both() {
        let a = Access::new(Some("ground".into()), Some("admin".into()), true);
        let cases = [
            (Role::Grounding, None, "401"),
            (Role::Grounding, Some("wrong"), "401"),
            (Role::Grounding, Some("ground"), "ok"),
            (Role::Grounding, Some("admin"), "ok"),
            (Role::Administration, None, "401"),
            (Role::Administration, Some("wrong"), "401"),
            (Role::Administration, Some("ground"), "403 not administrator"),
            (Role::Administration, Some("admin"), "ok"),
        ];
        for (role, token, want) in cases {
            assert_eq!(kind(a.check(role, &with(token))), want, "{role:?} with {token:?}");
        }
    }

    #[test]
    fn beyond_loopback_without_an_admin_key_administration_is_off_whatever_is_sent() {
        for grounding in [None, Some("ground".to_string())] {
            let a = Access::new(grounding.clone(), None, true);
            assert_eq!(a.administration(), Administration::Off);
            for token in [None, Some("ground"), Some("anything")] {
                assert_eq!(kind(a.check(Role::Administration, &with(token))), "403 off");
            }
            assert_eq!(kind(a.check(Role::Grounding, &with(grounding.as_deref()))), "ok");
        }
    }

    #[test]
    fn on_loopback_without_an_admin_key_administration_is_as_open_as_grounding() {
        let open = Access::new(None, None, false);
        assert_eq!(open.administration(), Administration::Open);
        assert_eq!(kind(open.check(Role::Administration, &with(None))), "ok");
        let keyed = Access::new(Some("ground".into()), Some(String::new()), false);
        assert_eq!(kind(keyed.check(Role::Administration, &with(None))), "401");
        assert_eq!(kind(keyed.check(Role::Administration, &with(Some("ground")))), "ok");
    }

    #[test]
    fn with_only_an_admin_key_grounding_is_open_and_administration_needs_the_key() {
        let a = Access::new(None, Some("admin".into()), true);
        assert_eq!(kind(a.check(Role::Grounding, &with(None))), "ok");
        assert_eq!(kind(a.check(Role::Administration, &with(None))), "401");
        assert_eq!(kind(a.check(Role::Administration, &with(Some("nope")))), "401");
        assert_eq!(kind(a.check(Role::Administration, &with(Some("admin")))), "ok");
    }

    #[test]
    fn a_browser_offers_its_key_as_a_subprotocol() {
        let a = Access::new(Some("ground".into()), Some("admin".into()), false);
        let mut h = HeaderMap::new();
        h.insert(header::SEC_WEBSOCKET_PROTOCOL, HeaderValue::from_static("zsg, bearer.admin"));
        assert_eq!(kind(a.check(Role::Administration, &h)), "ok");
        h.insert(header::AUTHORIZATION, HeaderValue::from_static("bearer ground"));
        assert_eq!(kind(a.check(Role::Grounding, &h)), "ok", "the scheme's name is case-insensitive");
    }
}
