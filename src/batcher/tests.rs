//! Batcher behaviour with a stand-in backend that records what it was asked to run.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::*;

/// Records the first image value of every item of every batch; sleeps `delay` per batch.
#[derive(Clone)]
struct Recorder {
    batches: Arc<Mutex<Vec<Vec<f32>>>>,
    delay: Duration,
}

impl Backend for Recorder {
    fn run(&mut self, batch: &BatchInputs) -> Result<Vec<RawOutput>, ModelError> {
        std::thread::sleep(self.delay);
        self.batches.lock().unwrap().push(batch.images.iter().map(|i| i[0]).collect());
        // Echo the tag so each caller can check it got its own answer.
        Ok(batch
            .images
            .iter()
            .map(|i| RawOutput { logits: vec![i[0]], regression: vec![0.0; 4], plural_logit: None, detections: None, tokens: None, class_probs: None, parts: Default::default() })
            .collect())
    }
}

fn setup(delay_ms: u64, cfg: BatchConfig) -> (Batcher, Arc<Mutex<Vec<Vec<f32>>>>) {
    let batches = Arc::new(Mutex::new(Vec::new()));
    let b = Batcher::spawn(Recorder { batches: batches.clone(), delay: Duration::from_millis(delay_ms) }, cfg, Arc::new(Metrics::new()));
    (b, batches)
}

fn input(tag: f32) -> ModelInput {
    ModelInput { image: vec![tag; 4], qvec: vec![0.0; 2], detector_image: None, trunk_image: None, classifier_crops: None }
}

fn later(ms: u64) -> Instant {
    Instant::now() + Duration::from_millis(ms)
}

#[tokio::test]
async fn concurrent_requests_share_a_batch_and_get_their_own_answers() {
    let (b, batches) = setup(5, BatchConfig { max_batch: 8, max_wait_us: 50_000, max_queue: 64 });
    let futs: Vec<_> = (0..6)
        .map(|k| {
            let b = b.clone();
            tokio::spawn(async move { (k, b.infer(input(k as f32), later(5000), 5000).await.unwrap()) })
        })
        .collect();
    for f in futs {
        let (k, done) = f.await.unwrap();
        assert_eq!(done.output.logits, vec![k as f32], "request {k} got someone else's answer");
        assert_eq!(done.batch_size, 6);
    }
    assert_eq!(batches.lock().unwrap().len(), 1, "six concurrent requests should form one batch");
}

#[tokio::test]
async fn max_batch_caps_the_batch() {
    let (b, batches) = setup(5, BatchConfig { max_batch: 2, max_wait_us: 50_000, max_queue: 64 });
    let futs: Vec<_> = (0..5)
        .map(|k| {
            let b = b.clone();
            tokio::spawn(async move { b.infer(input(k as f32), later(5000), 5000).await.unwrap() })
        })
        .collect();
    for f in futs {
        assert!(f.await.unwrap().batch_size <= 2);
    }
    assert!(batches.lock().unwrap().iter().all(|b| b.len() <= 2));
}

#[tokio::test]
async fn a_lone_request_starts_at_once_whatever_max_wait() {
    let (b, _) = setup(0, BatchConfig { max_batch: 8, max_wait_us: 300_000, max_queue: 64 });
    let t = Instant::now();
    let done = b.infer(input(1.0), later(5000), 5000).await.unwrap();
    assert_eq!(done.batch_size, 1);
    assert!(t.elapsed() < Duration::from_millis(100), "a lone request waited {:?} for company", t.elapsed());
}

#[tokio::test]
async fn requests_arriving_while_a_batch_runs_form_the_next_batch() {
    let (b, batches) = setup(150, BatchConfig { max_batch: 8, max_wait_us: 0, max_queue: 64 });
    let first = {
        let b = b.clone();
        tokio::spawn(async move { b.infer(input(0.0), later(5000), 5000).await.unwrap() })
    };
    tokio::time::sleep(Duration::from_millis(40)).await; // the first batch is running
    let later_ones: Vec<_> = (1..4)
        .map(|k| {
            let b = b.clone();
            tokio::spawn(async move { b.infer(input(k as f32), later(5000), 5000).await.unwrap() })
        })
        .collect();
    assert_eq!(first.await.unwrap().batch_size, 1);
    for f in later_ones {
        assert_eq!(f.await.unwrap().batch_size, 3);
    }
    assert_eq!(*batches.lock().unwrap(), vec![vec![0.0], vec![1.0, 2.0, 3.0]]);
}

#[tokio::test]
async fn a_full_queue_refuses_at_once() {
    let (b, _) = setup(300, BatchConfig { max_batch: 1, max_wait_us: 0, max_queue: 2 });
    // One job running, two waiting: the queue is full.
    let mut held = Vec::new();
    for k in 0..3 {
        let b = b.clone();
        held.push(tokio::spawn(async move { b.infer(input(k as f32), later(5000), 5000).await }));
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let t = Instant::now();
    let err = b.infer(input(9.0), later(5000), 5000).await.unwrap_err();
    assert!(matches!(err, BatchError::QueueFull { capacity: 2, retry_after_s: 1 }), "{err:?}");
    assert!(t.elapsed() < Duration::from_millis(20), "refusal took {:?}", t.elapsed());
    for h in held {
        h.await.unwrap().unwrap();
    }
}

#[tokio::test]
async fn a_dropped_client_never_reaches_the_model() {
    let (b, batches) = setup(200, BatchConfig { max_batch: 1, max_wait_us: 0, max_queue: 8 });
    let busy = {
        let b = b.clone();
        tokio::spawn(async move { b.infer(input(1.0), later(5000), 5000).await })
    };
    tokio::time::sleep(Duration::from_millis(30)).await;
    // Queued behind the busy batch, then abandoned by its client.
    let gone = {
        let b = b.clone();
        tokio::spawn(async move { b.infer(input(666.0), later(5000), 5000).await })
    };
    tokio::time::sleep(Duration::from_millis(30)).await;
    gone.abort();
    let _ = gone.await;
    busy.await.unwrap().unwrap();
    b.infer(input(2.0), later(5000), 5000).await.unwrap();
    let seen: Vec<f32> = batches.lock().unwrap().iter().flatten().copied().collect();
    assert_eq!(seen, vec![1.0, 2.0], "the abandoned request reached the model");
}

#[tokio::test]
async fn a_deadline_gives_timeout_and_the_expired_job_is_skipped() {
    let (b, batches) = setup(200, BatchConfig { max_batch: 1, max_wait_us: 0, max_queue: 8 });
    let busy = {
        let b = b.clone();
        tokio::spawn(async move { b.infer(input(1.0), later(5000), 5000).await })
    };
    tokio::time::sleep(Duration::from_millis(20)).await;
    let t = Instant::now();
    let err = b.infer(input(7.0), later(50), 50).await.unwrap_err();
    assert!(matches!(err, BatchError::Timeout { timeout_ms: 50 }), "{err:?}");
    assert!(t.elapsed() < Duration::from_millis(150));
    busy.await.unwrap().unwrap();
    b.infer(input(2.0), later(5000), 5000).await.unwrap();
    let seen: Vec<f32> = batches.lock().unwrap().iter().flatten().copied().collect();
    assert!(!seen.contains(&7.0), "an expired job was run: {seen:?}");
}

/// Panics on batches whose first image is tagged negative; counts recoveries.
struct Fragile {
    recoveries: Arc<Mutex<usize>>,
}

impl Backend for Fragile {
    fn run(&mut self, batch: &BatchInputs) -> Result<Vec<RawOutput>, ModelError> {
        assert!(batch.images[0][0] >= 0.0, "stand-in backend crash");
        Ok(batch
            .images
            .iter()
            .map(|i| RawOutput { logits: vec![i[0]], regression: vec![0.0; 4], plural_logit: None, detections: None, tokens: None, class_probs: None, parts: Default::default() })
            .collect())
    }

    fn recover(&mut self) -> Result<(), ModelError> {
        *self.recoveries.lock().unwrap() += 1;
        Ok(())
    }
}

#[tokio::test]
async fn a_panicking_backend_fails_its_batch_recovers_and_serves_the_next() {
    let recoveries = Arc::new(Mutex::new(0));
    let b = Batcher::spawn(Fragile { recoveries: recoveries.clone() }, BatchConfig { max_batch: 1, max_wait_us: 0, max_queue: 8 }, Arc::new(Metrics::new()));
    let err = b.infer(input(-1.0), later(5000), 5000).await.unwrap_err();
    assert!(matches!(&err, BatchError::Panicked(why) if why.contains("stand-in backend crash")), "{err}");
    let done = b.infer(input(2.0), later(5000), 5000).await.unwrap();
    assert_eq!(done.output.logits, vec![2.0]);
    assert_eq!(*recoveries.lock().unwrap(), 1);
    assert!(b.healthy());
}

/// Panics, then cannot recover.
struct Broken;

impl Backend for Broken {
    fn run(&mut self, _: &BatchInputs) -> Result<Vec<RawOutput>, ModelError> {
        panic!("stand-in backend crash")
    }

    fn recover(&mut self) -> Result<(), ModelError> {
        Err(ModelError::Inference("the stand-in cannot recover".into()))
    }
}

#[tokio::test]
async fn a_backend_that_cannot_recover_leaves_the_batcher_unhealthy() {
    let b = Batcher::spawn(Broken, BatchConfig { max_batch: 1, max_wait_us: 0, max_queue: 8 }, Arc::new(Metrics::new()));
    assert!(b.healthy());
    assert!(matches!(b.infer(input(1.0), later(5000), 5000).await, Err(BatchError::Panicked(_))));
    assert!(!b.healthy(), "readiness must turn off while the backend is broken");
}

/// Counts how many batches run at the same moment.
#[derive(Clone)]
struct Overlap {
    running: Arc<Mutex<(usize, usize)>>, // (now, most ever)
}

impl Backend for Overlap {
    fn run(&mut self, batch: &BatchInputs) -> Result<Vec<RawOutput>, ModelError> {
        {
            let mut r = self.running.lock().unwrap();
            r.0 += 1;
            r.1 = r.1.max(r.0);
        }
        std::thread::sleep(Duration::from_millis(150));
        self.running.lock().unwrap().0 -= 1;
        Ok(batch
            .images
            .iter()
            .map(|i| RawOutput { logits: vec![i[0]], regression: vec![0.0; 4], plural_logit: None, detections: None, tokens: None, class_probs: None, parts: Default::default() })
            .collect())
    }
}

#[tokio::test]
async fn model_instances_run_their_batches_side_by_side_from_one_queue() {
    let running = Arc::new(Mutex::new((0, 0)));
    let backends = vec![Overlap { running: running.clone() }, Overlap { running: running.clone() }];
    let b = Batcher::spawn_instances(backends, None, BatchConfig { max_batch: 1, max_wait_us: 0, max_queue: 8 }, Arc::new(Metrics::new()));
    let futs: Vec<_> = (0..4)
        .map(|k| {
            let b = b.clone();
            tokio::spawn(async move { b.infer(input(k as f32), later(5000), 5000).await.unwrap() })
        })
        .collect();
    for (k, f) in futs.into_iter().enumerate() {
        assert_eq!(f.await.unwrap().output.logits, vec![k as f32]);
    }
    assert_eq!(running.lock().unwrap().1, 2, "two instances should have run at once");
}

/// Answers with its own name in the regression, so a test sees which backend ran each request.
struct Named(f32, Arc<Mutex<(usize, usize)>>);

impl Backend for Named {
    fn run(&mut self, batch: &BatchInputs) -> Result<Vec<RawOutput>, ModelError> {
        Overlap { running: self.1.clone() }.run(batch)?;
        Ok(batch
            .images
            .iter()
            .map(|i| RawOutput { logits: vec![i[0]], regression: vec![self.0; 4], plural_logit: None, detections: None, tokens: None, class_probs: None, parts: Default::default() })
            .collect())
    }
}

#[tokio::test]
async fn a_lone_request_runs_on_the_solo_backend_and_a_crowd_on_the_instances() {
    let running = Arc::new(Mutex::new((0, 0)));
    let instances = vec![Named(1.0, running.clone()), Named(2.0, running.clone())];
    let b = Batcher::spawn_instances(instances, Some(Named(9.0, running.clone())), BatchConfig { max_batch: 1, max_wait_us: 0, max_queue: 8 }, Arc::new(Metrics::new()));
    for k in 0..2 {
        let done = b.infer(input(k as f32), later(5000), 5000).await.unwrap();
        assert_eq!(done.output.regression[0], 9.0, "request {k} came alone and should have had every core");
    }
    let futs: Vec<_> = (0..4)
        .map(|k| {
            let b = b.clone();
            tokio::spawn(async move { b.infer(input(k as f32), later(5000), 5000).await.unwrap() })
        })
        .collect();
    let mut ran_on = Vec::new();
    for (k, f) in futs.into_iter().enumerate() {
        let done = f.await.unwrap();
        assert_eq!(done.output.logits, vec![k as f32], "request {k} got someone else's answer");
        ran_on.push(done.output.regression[0]);
    }
    // The first of the crowd may find every instance idle; the rest find company and share out.
    assert!(ran_on.iter().filter(|&&n| n == 9.0).count() <= 1, "the solo backend ran {ran_on:?}");
    assert!(ran_on.contains(&1.0) && ran_on.contains(&2.0), "both instances should have worked: {ran_on:?}");
    assert!(running.lock().unwrap().1 >= 2);
}
