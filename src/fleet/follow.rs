//! The follower: one task per replica that keeps it in step with the store. It listens on a
//! connection of its own for the store's announcements, and looks anyway at a short interval
//! (an announcement lost with a connection is found at the next look); each look applies the log
//! after the last change it applied: examples learned, captures forgotten, the fleet's bundle
//! fetched and swapped in. On a start, and after the database was away, it first reads the whole
//! taught state at once. A lost connection is retried with back-off, never given up.

use std::sync::Arc;
use std::time::Duration;

use super::store::{ChangeKind, StoreError, CHANNEL};
use super::{Fleet, FleetError, FollowState};

/// The longest a change can go unseen when its announcement is lost.
const LOOK_EVERY: Duration = Duration::from_millis(500);
/// Back-off between attempts to reach the store, doubling up to the second.
const RETRY_FIRST: Duration = Duration::from_millis(250);
const RETRY_MOST: Duration = Duration::from_secs(5);

/// Follows the store until `shutdown` says the server stops.
pub async fn follow(fleet: Arc<Fleet>, mut shutdown: tokio::sync::broadcast::Receiver<()>) {
    let mut retry = RETRY_FIRST;
    // Whether the taught state must be read whole (at the start, and after the store was away:
    // deletions of that time are in the log too, but a whole read is as cheap and cannot miss).
    let mut whole = true;
    loop {
        let (tx, mut announced) = tokio::sync::mpsc::unbounded_channel();
        let connected = fleet.store.connect_listening(tx).await;
        match connected {
            Ok((client, driver)) => {
                let listening = client.batch_execute(&format!("LISTEN {CHANNEL}")).await;
                let mut outcome = listening.map_err(|e| FleetError::Store(StoreError::Unreachable { at: fleet.store.at().to_string(), problem: e.to_string() }));
                while outcome.is_ok() {
                    outcome = fleet.look(whole).await;
                    if outcome.is_err() {
                        break;
                    }
                    whole = false;
                    retry = RETRY_FIRST;
                    tokio::select! {
                        n = announced.recv() => if n.is_none() {
                            outcome = Err(FleetError::Store(StoreError::Unreachable { at: fleet.store.at().to_string(), problem: "the connection closed".into() }));
                        },
                        _ = fleet.wake.notified() => {}
                        _ = tokio::time::sleep(LOOK_EVERY) => {}
                        _ = shutdown.recv() => return,
                    }
                }
                driver.abort();
                if let Err(e) = outcome {
                    fleet.lost(&e);
                    whole = matches!(e, FleetError::Store(StoreError::Unreachable { .. } | StoreError::Misconfigured { .. })) || whole;
                }
            }
            Err(e) => fleet.lost(&FleetError::Store(e)),
        }
        tokio::select! {
            _ = tokio::time::sleep(retry) => {}
            _ = shutdown.recv() => return,
        }
        retry = (retry * 2).min(RETRY_MOST);
    }
}

impl Fleet {
    fn lost(&self, e: &FleetError) {
        let state = match e {
            FleetError::Store(StoreError::Unreachable { .. }) => FollowState::Unreachable,
            FleetError::Store(StoreError::Misconfigured { .. }) => FollowState::Misconfigured,
            _ => FollowState::CatchingUp,
        };
        let before = self.following();
        // Said once for as long as it lasts: a retry that meets the same refusal adds nothing.
        let again = before.state == state && before.error.as_deref() == Some(&e.to_string());
        match state {
            FollowState::Unreachable if before.state != FollowState::Unreachable => tracing::warn!(error = %e, "the shared store is away; grounding goes on with what this replica holds"),
            FollowState::Misconfigured if !again => tracing::error!(error = %e, "the shared store turns this replica away; fix the configuration (retrying meanwhile)"),
            FollowState::CatchingUp => tracing::warn!(error = %e, "a change of the shared store could not be applied; retrying"),
            _ => {}
        }
        self.set_following(|f| {
            f.state = state;
            f.error = Some(e.to_string());
        });
    }

    /// Applies what changed since the last look (everything, when `whole`).
    async fn look(&self, whole: bool) -> Result<(), FleetError> {
        let mut wanted = None;
        if whole {
            self.set_following(|f| f.state = FollowState::CatchingUp);
            self.store.migrate().await?;
            let snap = self.store.snapshot().await?;
            let n = snap.examples.len();
            self.grounder.replace_taught(snap.examples);
            wanted = snap.active.map(|v| (snap.seq, v));
            self.set_following(|f| f.applied = snap.seq);
            tracing::info!(examples = n, applied = snap.seq, "read the shared store's taught examples");
        }
        let applied = self.following().applied;
        let changes = self.store.changes_after(applied).await?;
        if !changes.is_empty() {
            self.set_following(|f| f.state = FollowState::CatchingUp);
        }
        for c in changes {
            match c.kind {
                ChangeKind::CaptureAdded => {
                    let examples = self.store.examples_of(&c.subject).await?;
                    self.grounder.remember(examples)?;
                }
                ChangeKind::CaptureDeleted => {
                    self.grounder.forget(&c.subject)?;
                }
                ChangeKind::BundleActivated => wanted = Some((c.seq, c.subject.clone())),
            }
            self.set_following(|f| f.applied = c.seq);
        }
        if let Some((seq, version)) = wanted.filter(|(_, v)| *v != self.models.current().version) {
            let swapped = match self.fetch_bundle(&version).await {
                Ok(dir) => self.models.swap_in(dir).await.map_err(FleetError::from),
                Err(e) => Err(e.into()),
            };
            match swapped {
                Ok(info) => tracing::info!(version = info.version, "serving the fleet's bundle"),
                Err(e) => {
                    // Looked at again from that change on (what follows it applies again, harmlessly).
                    self.set_following(|f| f.applied = f.applied.min(seq - 1));
                    return Err(e);
                }
            }
        }
        self.set_following(|f| {
            f.state = FollowState::Current;
            f.caught_up = true;
            f.error = None;
        });
        Ok(())
    }
}
