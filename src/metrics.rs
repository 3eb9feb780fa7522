//! Prometheus metrics: queue depth, batch sizes, latencies by stage, requests by outcome.

use prometheus::{Encoder, Histogram, HistogramOpts, IntCounterVec, IntGauge, Opts, Registry, TextEncoder};

/// All metrics of one server, registered in their own registry.
pub struct Metrics {
    /// The registry `/metrics` renders.
    registry: Registry,
    /// Jobs waiting for the inference worker.
    pub queue_depth: IntGauge,
    /// Items per inference batch.
    pub batch_size: Histogram,
    /// Seconds a job waited in the queue.
    pub queue_seconds: Histogram,
    /// Seconds per inference batch.
    pub inference_seconds: Histogram,
    /// Seconds of preprocessing per request.
    pub preprocess_seconds: Histogram,
    /// Seconds from request start to response.
    pub total_seconds: Histogram,
    /// Requests by route and outcome (`ok` or an error_type).
    pub requests: IntCounterVec,
    /// Jobs the worker skipped: client gone, or deadline passed before inference.
    pub skipped: IntCounterVec,
}

fn histogram(name: &str, help: &str, buckets: Vec<f64>) -> Histogram {
    Histogram::with_opts(HistogramOpts::new(name, help).buckets(buckets)).expect("valid histogram")
}

impl Metrics {
    /// Creates and registers every metric.
    pub fn new() -> Self {
        let lat = vec![0.001, 0.0025, 0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28, 2.56, 5.12, 10.24];
        let m = Self {
            registry: Registry::new(),
            queue_depth: IntGauge::new("zsg_queue_depth", "Jobs waiting for the inference worker").expect("valid gauge"),
            batch_size: histogram("zsg_batch_size", "Items per inference batch", vec![1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 32.0]),
            queue_seconds: histogram("zsg_queue_seconds", "Time a job waited in the queue", lat.clone()),
            inference_seconds: histogram("zsg_inference_seconds", "Time per inference batch", lat.clone()),
            preprocess_seconds: histogram("zsg_preprocess_seconds", "Decode and preprocessing time per request", lat.clone()),
            total_seconds: histogram("zsg_request_seconds", "Time from request start to response", lat),
            requests: IntCounterVec::new(Opts::new("zsg_requests_total", "Requests by route and outcome"), &["route", "outcome"]).expect("valid counter"),
            skipped: IntCounterVec::new(Opts::new("zsg_skipped_jobs_total", "Jobs dropped before inference"), &["reason"]).expect("valid counter"),
        };
        for c in [
            Box::new(m.queue_depth.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(m.batch_size.clone()),
            Box::new(m.queue_seconds.clone()),
            Box::new(m.inference_seconds.clone()),
            Box::new(m.preprocess_seconds.clone()),
            Box::new(m.total_seconds.clone()),
            Box::new(m.requests.clone()),
            Box::new(m.skipped.clone()),
        ] {
            m.registry.register(c).expect("unique metric names");
        }
        m
    }

    /// The Prometheus text exposition.
    pub fn render(&self) -> String {
        let mut buf = Vec::new();
        TextEncoder::new().encode(&self.registry.gather(), &mut buf).expect("text encoding");
        String::from_utf8(buf).expect("prometheus text is UTF-8")
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}
