//! One stream's state and its grounding worker: the settings its control messages set (checked
//! by the same functions as the form's fields), a one-frame slot where the newest frame waits,
//! and the worker that grounds it through the grounding core and queues the result.

use std::sync::Arc;
use std::time::Instant;

use axum::extract::ws::Message;
use tokio::sync::{mpsc, Mutex, Notify};

use super::frames::Decoded;
use super::protocol::{ChannelOrder, Control, DepthEncoding, Event, Frame, Mode, NoticeReason, RgbEncoding};
use crate::api::error::ApiError;
use crate::api::schema::{round_ms, GroundResponse};
use crate::api::AppState;
use crate::camera::{GivenIntrinsics, Intrinsics};
use crate::geometry::ply;
use crate::grounding::{Options, Request, Reservation};
use crate::input::{self, options as check, InputError, Limits};

/// Settings of one stream.
#[derive(Clone, Debug)]
pub(super) struct Settings {
    /// The phrase to ground; nothing is grounded until there is one.
    pub(super) query: Option<String>,
    /// Every frame, or the newest frame once per query.
    pub(super) mode: Mode,
    /// Distinct boxes per result.
    pub(super) top_k: usize,
    /// Least score of a returned box.
    pub(super) min_score: f32,
    /// Least calibrated confidence (None: the model's threshold).
    pub(super) min_confidence: Option<f32>,
    /// CLAHE override.
    pub(super) clahe: Option<bool>,
    /// What the frames are (None: the server's setting).
    pub(super) frames: Option<crate::config::Frames>,
    /// Intrinsics of the depth frames (None: the defaults, for registered frames of one size),
    /// with the frame size they are for when a camera_info said.
    pub(super) intrinsics: Option<GivenIntrinsics>,
    /// Depth units per metre (None: millimetres).
    pub(super) depth_scale: Option<f32>,
    /// Whether the best box's PLY follows each result.
    pub(super) clouds: bool,
    /// Whether each box with a cloud carries its mask.
    pub(super) mask: bool,
    /// The channel order of raw frames.
    pub(super) channel_order: ChannelOrder,
    /// Said on every result while the intrinsics come from a camera_info whose distortion is
    /// not applied, as POST /ground says it.
    pub(super) distortion_warning: Option<String>,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            query: None,
            mode: Mode::Continuous,
            top_k: 1,
            min_score: 0.0,
            min_confidence: None,
            clahe: None,
            frames: None,
            intrinsics: None,
            depth_scale: None,
            clouds: false,
            mask: false,
            channel_order: ChannelOrder::Rgb,
            distortion_warning: None,
        }
    }
}

/// The one-frame buffer and what the worker should do next.
#[derive(Default)]
pub(super) struct Slot {
    /// Newest frame not yet grounded, with its arrival time.
    pub(super) newest: Option<(Frame, Instant)>,
    /// Frames replaced before being grounded since the last result.
    pub(super) skipped: u64,
    /// In on_query mode: a query asked for the newest frame to be grounded.
    pub(super) triggered: bool,
    /// In on_query mode: the newest frame, grounded when a query arrives.
    pub(super) last: Option<(Frame, Instant)>,
    /// The stream's settings.
    pub(super) settings: Settings,
    /// Set when the stream ends: the worker stops after the grounding in flight.
    pub(super) closed: bool,
    /// Whether the client was told that frames wait for a query (once per stream).
    told_no_query: bool,
    /// Whether the client was told that clouds need depth in the frames (once per stream).
    told_no_depth: bool,
}

impl Slot {
    /// Keeps `frame` as the one to ground next (continuous) or on the next query (on_query);
    /// returns what the client should be told first, once per stream and not as an error: that
    /// frames wait for a query (continuous mode only: in on_query mode waiting is the normal
    /// state), or that clouds need depth.
    pub(super) fn offer(&mut self, frame: Frame) -> Option<NoticeReason> {
        let hint = if self.settings.query.is_none() && self.settings.mode == Mode::Continuous && !self.told_no_query {
            self.told_no_query = true;
            Some(NoticeReason::NeedsQuery)
        } else if self.settings.clouds && frame.depth_encoding == DepthEncoding::None && !self.told_no_depth {
            self.told_no_depth = true;
            Some(NoticeReason::NeedsDepth)
        } else {
            None
        };
        let now = Instant::now();
        // The newest frame is always kept for a query to ground, whichever the mode, so that a
        // query after a switch back to on_query grounds this frame and not an older one.
        if self.settings.mode == Mode::Continuous {
            if self.newest.is_some() {
                // Replaced before it was grounded: counted in the next result's `skipped`.
                self.skipped += 1;
            }
            self.newest = Some((frame.clone(), now));
        }
        self.last = Some((frame, now));
        hint
    }
}

/// What the writer sends: one message, or a result and its PLY, written back to back so that
/// nothing comes between them and neither goes without the other.
pub(super) enum Outgoing {
    /// Any single message.
    One(Message),
    /// A result announcing `"ply": true`, then its PLY.
    ResultWithPly(Message, Message),
}

impl From<Message> for Outgoing {
    fn from(m: Message) -> Self {
        Outgoing::One(m)
    }
}

/// A server event as a text message.
pub(super) fn event(e: &Event) -> Message {
    // Events are plain data (strings, numbers, options): serialising them cannot fail.
    Message::Text(serde_json::to_string(e).unwrap_or_default().into())
}

/// A notice event: not an error.
pub(super) fn notice_event(reason: NoticeReason) -> Message {
    event(&Event::Notice { reason, message: reason.message().to_string() })
}

/// An error event; the stream stays open.
pub(super) fn error_event(e: &ApiError, frame_id: Option<u64>) -> Message {
    event(&Event::Error { error_type: e.error_type(), error: e.to_string(), frame_id })
}

fn invalid(field: &'static str, problem: impl Into<String>) -> ApiError {
    InputError::InvalidField { field, problem: problem.into() }.into()
}

/// The serving bundle's thresholds, which a stream that sets none is answered with.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Thresholds {
    /// The ZSG network's (None: the bundle has no calibration, and a stream may set none).
    pub(super) network: Option<f32>,
    /// The composed route's, on photographs (None: the bundle has no composed route).
    pub(super) photo: Option<f32>,
}

impl Thresholds {
    /// The thresholds of `model`.
    pub(super) fn of(model: &crate::grounding::LoadedModel) -> Self {
        Self { network: model.decoder.confidence.map(|r| r.min_confidence), photo: model.composer.as_ref().map(|c| c.min_confidence()) }
    }
}

/// Applies a control message and answers with the settings now in force, the bundle's own
/// values where the stream set none.
pub(super) async fn apply(slot: &Mutex<Slot>, c: Control, thresholds: Thresholds, limits: &Limits) -> Message {
    match update(&mut *slot.lock().await, c, thresholds.network.is_some(), limits) {
        Ok(st) => event(&Event::Config {
            query: st.query.clone(),
            mode: st.mode,
            top_k: st.top_k,
            min_score: st.min_score,
            min_confidence: st.min_confidence.or(thresholds.network),
            photo_min_confidence: thresholds.photo.map(|t| st.min_confidence.unwrap_or(t)),
            clahe: st.clahe,
            frames: st.frames,
            intrinsics: st.intrinsics.map(|g| g.k),
            intrinsics_for: st.intrinsics.and_then(|g| g.size).map(|(w, h)| [w, h]),
            depth_scale: st.depth_scale.unwrap_or(input::depth::DEFAULT_DEPTH_SCALE),
            clouds: st.clouds,
            mask: st.mask,
            channel_order: st.channel_order,
        }),
        Err(e) => error_event(&e, None),
    }
}

/// Checks every field first, then applies them all: a refused message changes nothing.
pub(super) fn update(s: &mut Slot, c: Control, calibrated: bool, limits: &Limits) -> Result<Settings, ApiError> {
    match c {
        Control::Query { query } => {
            check::query(&query, limits)?;
            s.settings.query = Some(query);
            if s.settings.mode == Mode::OnQuery {
                s.triggered = true;
            }
        }
        Control::Capture { .. } => return Err(ApiError::OutOfTurn("a capture changes no settings; the session records it".into())),
        Control::Config { query, mode, top_k, min_score, min_confidence, clahe, frames, intrinsics, camera_info, depth_scale, clouds, mask, channel_order } => {
            if let Some(q) = &query {
                check::query(q, limits)?;
            }
            let top_k = top_k.map(|k| check::top_k(k, limits)).transpose()?;
            let min_score = min_score.map(|m| check::unit_interval("min_score", m)).transpose()?;
            let min_confidence = min_confidence.map(|m| check::unit_interval("min_confidence", m)).transpose()?;
            if min_confidence.is_some() && !calibrated {
                return Err(invalid("min_confidence", crate::model::NotCalibrated.to_string()));
            }
            let (intrinsics, distortion) = match (intrinsics, camera_info) {
                (Some(_), Some(_)) => return Err(invalid("camera_info", "camera_info and intrinsics are alternatives: give one of them")),
                (Some(k), None) => (Some(input::depth::check(k, "intrinsics")?.into()), Some(None)),
                (None, Some(ci)) => (Some(Intrinsics::from_camera_info_value(&ci).map_err(|e| invalid("camera_info", e.to_string()))?), Some(input::depth::distortion_warning(&ci.to_string()))),
                (None, None) => (None, None),
            };
            let depth_scale = depth_scale.map(check::depth_scale).transpose()?;
            let st = &mut s.settings;
            st.query = query.or(st.query.take());
            st.top_k = top_k.unwrap_or(st.top_k);
            st.min_score = min_score.unwrap_or(st.min_score);
            st.min_confidence = min_confidence.or(st.min_confidence);
            st.intrinsics = intrinsics.or(st.intrinsics);
            // New intrinsics replace what was said of the old ones.
            if let Some(d) = distortion {
                st.distortion_warning = d;
            }
            st.depth_scale = depth_scale.or(st.depth_scale);
            st.clahe = clahe.or(st.clahe);
            st.frames = frames.or(st.frames);
            st.clouds = clouds.unwrap_or(st.clouds);
            st.mask = mask.unwrap_or(st.mask);
            st.channel_order = channel_order.unwrap_or(st.channel_order);
            // A change of mode: the frame waiting in continuous mode is not grounded (it stays
            // the one a query grounds) and counts as skipped. The same mode again changes nothing.
            if let Some(m) = mode.filter(|m| *m != st.mode) {
                st.mode = m;
                if s.newest.take().is_some() {
                    s.skipped += 1;
                }
            }
        }
    }
    Ok(s.settings.clone())
}

/// The next frame to ground, if any, with its arrival, the frames skipped before it and the settings.
fn next_job(s: &mut Slot) -> Option<(Frame, Instant, u64, Settings)> {
    s.settings.query.as_ref()?;
    let (frame, arrived) = match s.settings.mode {
        Mode::Continuous => s.newest.take(),
        Mode::OnQuery if s.triggered => {
            s.triggered = false;
            s.last.clone()
        }
        Mode::OnQuery => None,
    }?;
    Some((frame, arrived, std::mem::take(&mut s.skipped), s.settings.clone()))
}

/// Grounds the slot's frames until the stream closes; results go out on `out`.
pub(super) async fn work(app: Arc<AppState>, slot: Arc<Mutex<Slot>>, wake: Arc<Notify>, out: mpsc::Sender<Outgoing>) {
    loop {
        wake.notified().await;
        loop {
            let job = {
                let mut s = slot.lock().await;
                if s.closed {
                    return;
                }
                next_job(&mut s)
            };
            let Some((frame, arrived, skipped, st)) = job else { break };
            if !ground(&app, frame, arrived, skipped, st, &out).await {
                // No result carried the count of the frames this one replaced: the next one will.
                slot.lock().await.skipped += skipped;
            }
        }
    }
}

/// Grounds one frame and queues its result (and PLY) or its error; whether a result, carrying
/// `skipped`, went out.
async fn ground(app: &AppState, frame: Frame, arrived: Instant, skipped: u64, st: Settings, out: &mpsc::Sender<Outgoing>) -> bool {
    let (id, ts, max_pixels) = (frame.id, frame.timestamp_us, app.limits.image_pixels);
    // What the frame and the settings got that they probably did not mean, as POST /ground says.
    let mut warnings: Vec<String> = if frame.rgb_encoding == RgbEncoding::Raw { None } else { input::image::colour_warning(&frame.rgb) }.into_iter().collect();
    warnings.extend(st.distortion_warning.clone());
    let settings = st.clone();
    let decoded = decode(app, frame, settings, arrived, max_pixels).await;
    let ((rgb, depth), held, decode_ms) = match decoded {
        Ok(d) => d,
        Err(e) => {
            let _ = out.try_send(error_event(&e, Some(id)).into());
            return false;
        }
    };
    let options = Options { top_k: st.top_k, min_score: st.min_score, min_confidence: st.min_confidence, clahe: st.clahe, frames: st.frames, mask: st.mask };
    warnings.extend(input::decoded_warnings(&rgb, depth.is_some() && st.intrinsics.is_none()));
    let query = st.query.clone().unwrap_or_default();
    let grounded = app.grounder.ground(Request { frame: rgb, depth, query, options, start: arrived }).await;
    drop(held);
    match grounded {
        Ok(mut g) => {
            g.timing.decode = decode_ms;
            let cloud = if st.clouds { g.clouds.as_ref().and_then(|c| c.first()).and_then(|c| c.as_ref().ok()).map(|c| ply::write(c, ply::PlyFormat::Binary)) } else { None };
            let result = event(&Event::Result {
                frame_id: id,
                timestamp_us: ts,
                latency_ms: round_ms(arrived.elapsed().as_secs_f64() * 1e3),
                skipped,
                ply: cloud.is_some(),
                result: Box::new(GroundResponse::from_grounding(&g).with_warnings(warnings)),
            });
            // Result and PLY are one item of the queue: both go out, back to back, or neither.
            let item = match cloud {
                Some(p) => Outgoing::ResultWithPly(result, Message::Binary(p.into())),
                None => Outgoing::One(result),
            };
            if out.try_send(item).is_ok() {
                true
            } else {
                app.metrics.skipped.with_label_values(&["ws_slow_reader"]).inc();
                false
            }
        }
        Err(e) => {
            let _ = out.try_send(error_event(&e.into(), Some(id)).into());
            false
        }
    }
}

/// Decodes a frame within the frame budget (waiting for room until its deadline), with the
/// reservation that keeps what the decoded frames hold and the milliseconds the decode took.
async fn decode(app: &AppState, frame: Frame, st: Settings, arrived: Instant, max_pixels: u64) -> Result<(Decoded, Reservation, f64), ApiError> {
    let deadline = arrived + app.grounder.timeout();
    let cost = super::frames::cost(&frame, max_pixels)?;
    let mut held = app.grounder.reserve_frames(cost.peak, deadline).await?;
    let (decoded, millis) = app
        .grounder
        .cpu()
        .run(move || {
            let began = Instant::now();
            (super::frames::decode(&frame, &st, max_pixels), began.elapsed().as_secs_f64() * 1e3)
        })
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    held.shrink_to(cost.held);
    Ok((decoded?, held, millis))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::api::error::ErrorType;

    fn config(json: &str) -> Control {
        serde_json::from_str(json).unwrap()
    }

    fn frame(id: u64, depth: DepthEncoding) -> Frame {
        Frame { id, timestamp_us: 0, width: 1, height: 1, rgb_encoding: super::super::protocol::RgbEncoding::Raw, depth_encoding: depth, rgb: vec![0; 3], depth: vec![] }
    }

    #[test]
    fn a_stream_is_told_once_that_frames_wait_for_a_query_and_that_clouds_need_depth() {
        let mut s = Slot::default();
        assert_eq!(s.offer(frame(1, DepthEncoding::None)), Some(NoticeReason::NeedsQuery));
        assert!(s.offer(frame(2, DepthEncoding::None)).is_none(), "told once");
        s.settings.query = Some("the mug".into());
        s.settings.clouds = true;
        assert_eq!(s.offer(frame(3, DepthEncoding::None)), Some(NoticeReason::NeedsDepth));
        assert!(s.offer(frame(4, DepthEncoding::None)).is_none());
        assert_eq!(s.skipped, 3, "frames replaced before being grounded are counted");
    }

    #[test]
    fn frames_before_the_first_query_in_on_query_mode_are_the_normal_state_and_say_nothing() {
        let mut s = Slot::default();
        s.settings.mode = Mode::OnQuery;
        for id in 0..5 {
            assert_eq!(s.offer(frame(id, DepthEncoding::None)), None);
        }
        assert!(s.last.is_some(), "the newest frame waits for the query");
    }

    #[test]
    fn the_same_mode_again_keeps_the_waiting_frame_and_a_change_counts_it_as_skipped() {
        let limits = Limits::default();
        let mut s = Slot::default();
        update(&mut s, config(r#"{"type":"config","query":"the mug","mode":"continuous"}"#), false, &limits).unwrap();
        s.offer(frame(1, DepthEncoding::None));
        update(&mut s, config(r#"{"type":"config","mode":"continuous","top_k":2}"#), false, &limits).unwrap();
        assert_eq!(s.newest.as_ref().map(|f| f.0.id), Some(1), "an unchanged mode must not drop the waiting frame");
        update(&mut s, config(r#"{"type":"config","mode":"on_query"}"#), false, &limits).unwrap();
        assert!(s.newest.is_none());
        assert_eq!(s.skipped, 1, "the frame dropped by the switch is counted");
    }

    #[test]
    fn a_query_after_switching_back_to_on_query_grounds_the_newest_frame() {
        let limits = Limits::default();
        let mut s = Slot::default();
        update(&mut s, config(r#"{"type":"config","query":"the mug","mode":"on_query"}"#), false, &limits).unwrap();
        s.offer(frame(1, DepthEncoding::None));
        update(&mut s, config(r#"{"type":"config","mode":"continuous"}"#), false, &limits).unwrap();
        s.offer(frame(2, DepthEncoding::None));
        assert_eq!(next_job(&mut s).map(|j| j.0.id), Some(2));
        s.offer(frame(3, DepthEncoding::None));
        update(&mut s, config(r#"{"type":"config","mode":"on_query"}"#), false, &limits).unwrap();
        update(&mut s, Control::Query { query: "the mug".into() }, false, &limits).unwrap();
        assert_eq!(next_job(&mut s).map(|j| j.0.id), Some(3), "the query must ground the newest frame, not one from before the switch");
    }

    #[test]
    fn control_fields_are_checked_like_the_form_and_a_refused_message_changes_nothing() {
        let limits = Limits::default();
        let mut s = Slot::default();
        update(&mut s, config(r#"{"type":"config","query":"the mug","top_k":3}"#), false, &limits).unwrap();
        assert_eq!((s.settings.query.as_deref(), s.settings.top_k), (Some("the mug"), 3));
        for bad in [r#"{"type":"config","top_k":0,"query":"the bowl"}"#, r#"{"type":"config","min_score":2,"top_k":5}"#, r#"{"type":"config","query":"   "}"#, r#"{"type":"config","depth_scale":-1}"#]
        {
            let e = update(&mut s, config(bad), false, &limits).unwrap_err();
            assert!(matches!(e.error_type(), ErrorType::InvalidField | ErrorType::EmptyQuery), "{bad}: {e}");
            assert_eq!((s.settings.query.as_deref(), s.settings.top_k), (Some("the mug"), 3), "{bad} changed the settings");
        }
        let e = update(&mut s, config(r#"{"type":"config","min_confidence":0.5}"#), false, &limits).unwrap_err();
        assert!(e.to_string().contains("min_confidence"), "{e}");
        assert!(update(&mut s, config(r#"{"type":"config","min_confidence":0.5}"#), true, &limits).is_ok());
        assert!(update(&mut s, Control::Query { query: "x".repeat(limits.query_bytes + 1) }, true, &limits).is_err());
    }

    #[tokio::test]
    async fn the_config_echo_shows_the_values_in_force_the_bundles_where_the_stream_set_none() {
        let limits = Limits::default();
        let slot = Mutex::new(Slot::default());
        let bundle = Thresholds { network: Some(0.61), photo: Some(0.8) };
        let echo = |m: Message| -> serde_json::Value {
            let Message::Text(t) = m else { panic!("not a text message") };
            serde_json::from_str(t.as_str()).unwrap()
        };
        let v = echo(apply(&slot, config(r#"{"type":"config","query":"the mug"}"#), bundle, &limits).await);
        assert_eq!((v["min_confidence"].as_f64(), v["photo_min_confidence"].as_f64(), v["depth_scale"].as_f64()), (Some(0.61), Some(0.8), Some(1000.0)), "{v}");
        assert_eq!(v["channel_order"], "rgb", "{v}");
        let v = echo(apply(&slot, config(r#"{"type":"config","min_confidence":0.3,"depth_scale":4000,"channel_order":"bgr"}"#), bundle, &limits).await);
        assert_eq!((v["min_confidence"].as_f64(), v["photo_min_confidence"].as_f64(), v["depth_scale"].as_f64()), (Some(0.3), Some(0.3), Some(4000.0)), "{v}");
        assert_eq!(v["channel_order"], "bgr", "{v}");
    }

    #[tokio::test]
    async fn a_stream_takes_a_camera_info_and_its_config_answer_echoes_every_setting() {
        let limits = Limits::default();
        let slot = Mutex::new(Slot::default());
        let ci = r#"{"type":"config","depth_scale":5000,"min_score":0.2,"camera_info":{"width":1280,"height":960,"K":[1140.6,0,640,0,1140.6,480,0,0,1]}}"#;
        let Message::Text(answer) = apply(&slot, config(ci), Thresholds::default(), &limits).await else { panic!("not a text message") };
        let v: serde_json::Value = serde_json::from_str(answer.as_str()).unwrap();
        assert_eq!(v["type"], "config", "{v}");
        assert_eq!((v["depth_scale"].as_f64(), v["min_score"].as_f64()), (Some(5000.0), Some(0.2)), "{v}");
        assert_eq!((v["intrinsics"]["fx"].as_f64(), v["intrinsics_for"].clone()), (Some(1140.6), serde_json::json!([1280, 960])), "{v}");
        assert!(v["min_confidence"].is_null() && v["clahe"].is_null() && v.get("photo_min_confidence").is_none(), "{v}");
        // A 640×480 frame reads the 1280×960 calibration scaled by a half.
        let g = slot.lock().await.settings.intrinsics.unwrap();
        assert_eq!(g.for_frame((640, 480)).unwrap().cx, 320.0);
        // Both ways of giving intrinsics at once: refused as alternatives, nothing changed.
        let both = r#"{"type":"config","intrinsics":{"fx":1,"fy":1,"cx":0,"cy":0},"camera_info":{"K":[1,0,0,0,1,0,0,0,1]}}"#;
        let e = update(&mut *slot.lock().await, config(both), false, &limits).unwrap_err();
        assert!(e.to_string().contains("alternatives"), "{e}");
        assert_eq!(slot.lock().await.settings.intrinsics, Some(g));
    }
}
