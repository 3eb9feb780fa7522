//! The OpenAPI 3.1 document, generated from the handlers and wire types with utoipa. Error
//! examples are filled in from real serialisation of [`ApiError`], so they cannot drift.

use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::openapi::{ContentBuilder, OpenApi as Doc, Ref, RefOr, ResponseBuilder};
use utoipa::{Modify, OpenApi};

use super::error::ApiError;

/// The API description.
#[derive(OpenApi)]
#[openapi(
    info(title = "zsg-serve", description = "Point at an object with words: an RGB frame and a phrase in, the referred object's box out (ZSGNet, CPU real-time)."),
    paths(super::ground::ground, super::ws::upgrade, super::health::healthz, super::health::readyz, super::health::info, super::health::metrics, super::capture::add, super::capture::list, super::capture::get_one, super::capture::image, super::capture::delete, super::model::reload, super::model::rollback, super::finetune::start, super::finetune::status, super::finetune::cancel),
    modifiers(&ErrorExamples, &Bearer),
    tags((name = "grounding", description = "Grounding phrases in images"), (name = "few-shot", description = "Samples recorded from the service's own frames, for fine-tuning"), (name = "operations", description = "Health, readiness, info and metrics"))
)]
pub struct ApiDoc;

struct Bearer;

impl Modify for Bearer {
    fn modify(&self, doc: &mut Doc) {
        let comps = doc.components.get_or_insert_with(Default::default);
        comps.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).description(Some("Required on inference routes when the server runs with ZSG_API_KEY")).build()),
        );
    }
}

struct ErrorExamples;

impl Modify for ErrorExamples {
    fn modify(&self, doc: &mut Doc) {
        let examples = ApiError::examples();
        // Answers every route can give besides its own: another method (the router's 405, with
        // `Allow`) and a bug (500).
        let error = |what: &str| {
            let body = ContentBuilder::new().schema(Some(Ref::from_schema_name("ErrorBody"))).build();
            RefOr::T(ResponseBuilder::new().description(what).content("application/json", body).build())
        };
        for item in doc.paths.paths.values_mut() {
            for op in [&mut item.get, &mut item.post, &mut item.delete].into_iter().flatten() {
                op.responses.responses.entry("405".into()).or_insert_with(|| error("Method not allowed; the `Allow` header lists the route's methods"));
                op.responses.responses.entry("500".into()).or_insert_with(|| error("Internal error (a bug; it is logged)"));
                for (status, resp) in op.responses.responses.iter_mut() {
                    let (RefOr::T(resp), Ok(code)) = (resp, status.parse::<u16>()) else { continue };
                    let Some(example) = examples.iter().find(|e| e.status().as_u16() == code) else { continue };
                    if let Some(content) = resp.content.get_mut("application/json") {
                        content.example = Some(serde_json::to_value(example.body()).expect("error bodies serialise"));
                    }
                }
            }
        }
    }
}

/// The spec as pretty JSON with a trailing newline (the form committed in `openapi/openapi.json`).
pub fn json() -> String {
    ApiDoc::openapi().to_pretty_json().expect("the OpenAPI document serialises") + "\n"
}

#[cfg(test)]
mod tests {
    #[test]
    fn committed_spec_matches_the_code() {
        let committed = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json")).unwrap_or_default();
        assert!(committed == super::json(), "openapi/openapi.json is stale: run `make openapi` (zsg openapi > openapi/openapi.json)");
    }

    #[test]
    fn documented_ranges_are_the_ones_the_server_checks() {
        let doc: serde_json::Value = serde_json::from_str(&super::json()).unwrap();
        let form = &doc["components"]["schemas"]["GroundForm"]["properties"];
        let limits = crate::input::Limits::default();
        assert_eq!((form["top_k"]["minimum"].as_f64(), form["top_k"]["maximum"].as_f64()), (Some(1.0), Some(limits.top_k as f64)), "{}", form["top_k"]);
        for unit in ["min_score", "min_confidence"] {
            assert_eq!((form[unit]["minimum"].as_f64(), form[unit]["maximum"].as_f64()), (Some(0.0), Some(1.0)), "{unit}: {}", form[unit]);
            assert!(crate::input::options::unit_interval("x", 1.01).is_err() && crate::input::options::unit_interval("x", 1.0).is_ok());
        }
        assert!(crate::input::options::top_k(limits.top_k + 1, &limits).is_err());
    }

    #[test]
    fn every_error_response_has_a_real_example() {
        let doc: serde_json::Value = serde_json::from_str(&super::json()).unwrap();
        let ground = &doc["paths"]["/ground"]["post"]["responses"];
        for code in ["400", "401", "413", "422", "429", "503", "504"] {
            let ex = &ground[code]["content"]["application/json"]["example"];
            assert!(ex["error_type"].is_string() && ex["error"].is_string(), "no example for {code}: {ex}");
        }
    }
}
