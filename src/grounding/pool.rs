//! The CPU work of requests (decoding, preprocessing, point clouds) on a bounded number of
//! blocking threads: as many at once as there are cores, so that under load that work takes
//! turns instead of crowding out the inference threads, and a burst cannot start hundreds of
//! decodes at once. Its threads run below the async runtime's priority (`crate::priority`).

use std::sync::Arc;

use tokio::sync::Semaphore;

/// A cap on the blocking CPU work running at once; clone freely.
#[derive(Clone)]
pub struct CpuPool {
    /// One permit per task allowed to run at once.
    permits: Arc<Semaphore>,
}

/// The task panicked or the runtime is shutting down.
#[derive(Debug, thiserror::Error)]
#[error("a preprocessing task failed: {0}")]
pub struct PoolError(String);

impl CpuPool {
    /// A pool running at most `size` tasks at once.
    pub fn new(size: usize) -> Self {
        Self { permits: Arc::new(Semaphore::new(size.max(1))) }
    }

    /// Runs `work` on a blocking thread once a place is free, and returns its result.
    pub async fn run<T: Send + 'static>(&self, work: impl FnOnce() -> T + Send + 'static) -> Result<T, PoolError> {
        let permit = self.permits.clone().acquire_owned().await.map_err(|e| PoolError(e.to_string()))?;
        Self::start(permit, work).await
    }

    /// As [`CpuPool::run`] for work that is useless after `deadline`: None, without running it,
    /// when no place came free by then (a request that would time out anyway costs nothing).
    pub async fn run_by<T: Send + 'static>(&self, deadline: std::time::Instant, work: impl FnOnce() -> T + Send + 'static) -> Result<Option<T>, PoolError> {
        match tokio::time::timeout_at(deadline.into(), self.permits.clone().acquire_owned()).await {
            Err(_) => Ok(None),
            Ok(permit) => Self::start(permit.map_err(|e| PoolError(e.to_string()))?, work).await.map(Some),
        }
    }

    async fn start<T: Send + 'static>(permit: tokio::sync::OwnedSemaphorePermit, work: impl FnOnce() -> T + Send + 'static) -> Result<T, PoolError> {
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            crate::priority::lower_this_thread();
            work()
        })
        .await
        .map_err(|e| PoolError(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::time::Duration;

    use super::*;

    #[tokio::test]
    async fn no_more_tasks_run_at_once_than_the_pool_allows() {
        let pool = CpuPool::new(2);
        let (now, most) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
        let tasks: Vec<_> = (0..8)
            .map(|k| {
                let (pool, now, most) = (pool.clone(), now.clone(), most.clone());
                tokio::spawn(async move {
                    pool.run(move || {
                        let n = now.fetch_add(1, Ordering::SeqCst) + 1;
                        most.fetch_max(n, Ordering::SeqCst);
                        std::thread::sleep(Duration::from_millis(20));
                        now.fetch_sub(1, Ordering::SeqCst);
                        k
                    })
                    .await
                    .unwrap()
                })
            })
            .collect();
        for (k, t) in tasks.into_iter().enumerate() {
            assert_eq!(t.await.unwrap(), k);
        }
        assert_eq!(most.load(Ordering::SeqCst), 2);
    }

    #[tokio::test]
    async fn work_that_cannot_start_by_its_deadline_is_not_run() {
        let pool = CpuPool::new(1);
        let busy = pool.clone();
        let hold = tokio::spawn(async move { busy.run(|| std::thread::sleep(Duration::from_millis(300))).await });
        tokio::time::sleep(Duration::from_millis(50)).await;
        let ran = Arc::new(AtomicUsize::new(0));
        let r = ran.clone();
        let late = pool.run_by(std::time::Instant::now() + Duration::from_millis(50), move || r.fetch_add(1, Ordering::SeqCst)).await.unwrap();
        assert!(late.is_none());
        hold.await.unwrap().unwrap();
        assert_eq!(ran.load(Ordering::SeqCst), 0, "late work must not run");
        assert_eq!(pool.run_by(std::time::Instant::now() + Duration::from_secs(5), || 3).await.unwrap(), Some(3));
    }

    #[tokio::test]
    async fn a_panicking_task_is_an_error_and_frees_its_place() {
        let pool = CpuPool::new(1);
        assert!(pool.run(|| panic!("boom")).await.is_err());
        assert_eq!(pool.run(|| 7).await.unwrap(), 7);
    }
}
