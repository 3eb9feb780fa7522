//! `/model`: put another bundle in service without a restart, or go back to the one before.
//! The new bundle is loaded, checked and warmed before it takes a single request; requests in
//! flight finish on the model they started with (`crate::models`). On a fleet the swap is the
//! fleet's: made here, recorded in the shared store, and followed by every replica.

use std::sync::Arc;

use axum::extract::rejection::JsonRejection;
use axum::extract::State;
use axum::Json;
use serde::Deserialize;
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::health::ModelInfo;
use super::AppState;
use crate::input::InputError;

/// Which bundle to load.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(crate) struct Reload {
    /// The bundle directory, as the server sees it, inside one of the server's bundle roots
    /// (`ZSG_BUNDLE_ROOTS`); default: the serving bundle's own (to pick up files replaced in place).
    pub dir: Option<String>,
}

/// Load a bundle and put it in service.
#[utoipa::path(post, path = "/model/reload", tag = "few-shot", request_body(content = Reload, description = "`{}` reloads the serving bundle's directory"), responses(
    (status = 200, description = "In service; the bundle now serving", body = ModelInfo),
    (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    (status = 403, description = "Not an administrator's key, or administration is off (a server beyond loopback without ZSG_ADMIN_KEY)", body = ErrorBody),
    (status = 409, description = "Another bundle is being loaded", body = ErrorBody),
    (status = 503, description = "On a fleet: the shared store is away (the serving model is unchanged)", body = ErrorBody),
    (status = 422, description = "Not a bundle this server can serve, or a directory outside the bundle roots, with the reason; the serving model is unchanged", body = ErrorBody),
), security((), ("bearer" = [])))]
pub(crate) async fn reload(State(app): State<Arc<AppState>>, body: Result<Json<serde_json::Value>, JsonRejection>) -> Result<Json<ModelInfo>, ApiError> {
    let Json(v) = body?;
    // An object only: serde would also read a struct from an array (`[null]` as `{}`).
    if !v.is_object() {
        return Err(ApiError::Input(InputError::InvalidField { field: "body", problem: "must be a JSON object, such as {} or {\"dir\": \"...\"}".into() }));
    }
    let r: Reload = serde_json::from_value(v).map_err(|e| ApiError::Input(InputError::InvalidField { field: "body", problem: e.to_string() }))?;
    let dir = match r.dir {
        Some(asked) => app.bundle_roots.confine("dir", &asked)?,
        None => app.models.current().dir,
    };
    let info = match &app.fleet {
        Some(fleet) => fleet.activate(dir).await?,
        None => app.models.swap_in(dir).await?,
    };
    Ok(Json(ModelInfo::from(&info)))
}

/// Put the bundle that served before the last swap back in service.
#[utoipa::path(post, path = "/model/rollback", tag = "few-shot", responses(
    (status = 200, description = "In service again; the bundle now serving", body = ModelInfo),
    (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    (status = 403, description = "Not an administrator's key, or administration is off (a server beyond loopback without ZSG_ADMIN_KEY)", body = ErrorBody),
    (status = 409, description = "Nothing to go back to, or another bundle is being loaded", body = ErrorBody),
    (status = 503, description = "On a fleet: the shared store is away (the serving model is unchanged)", body = ErrorBody),
    (status = 422, description = "The previous bundle no longer loads or has changed", body = ErrorBody),
), security((), ("bearer" = [])))]
pub(crate) async fn rollback(State(app): State<Arc<AppState>>) -> Result<Json<ModelInfo>, ApiError> {
    let info = match &app.fleet {
        Some(fleet) => fleet.roll_back().await?,
        None => app.models.roll_back().await?,
    };
    Ok(Json(ModelInfo::from(&info)))
}
