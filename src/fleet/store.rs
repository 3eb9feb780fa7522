//! The shared store's SQL: captures and what they taught, bundles as content-addressed files,
//! the fleet's activations, and the log of changes. Every change is written with its log row in
//! one transaction (a capture is stored with its examples or not at all) under one advisory
//! lock, so that log numbers commit in the order they were given and a follower reading "after
//! N" never skips one; `NOTIFY` announces it at commit. Knows nothing of HTTP.

use std::path::Path;
use std::time::Duration;

use deadpool_postgres::{Manager, ManagerConfig, Pool, RecyclingMethod, Runtime};
use tokio_postgres::NoTls;

use crate::capture::{CaptureError, CaptureLimits, NewCapture};
use crate::compose::Example;
use crate::dataset::Sample;

/// The schema's migrations, oldest first: (version, SQL). Released files are never edited.
const MIGRATIONS: &[(i32, &str)] = &[(1, include_str!("../../migrations/0001_shared_store.sql"))];
/// Advisory lock keys ("zsg" and a number): migrating, writing a change, running a job.
const MIGRATE_LOCK: i64 = 0x7a73_6701;
const CHANGE_LOCK: i64 = 0x7a73_6702;
const JOB_LOCK: i64 = 0x7a73_6703;
/// The channel changes are announced on.
pub(crate) const CHANNEL: &str = "zsg_changes";
/// How long a request waits for a connection, or to make one, before it is told the store is away.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);

/// Why the shared store did not do what was asked.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database cannot be reached (down, restarting, or the network between).
    #[error(
        "the shared store (PostgreSQL at {at}) cannot be reached: {problem}; grounding goes on with what this replica holds, and teaching and administration come back with the database (retry then)"
    )]
    Unreachable {
        /// Where the database is (host and port; never the password).
        at: String,
        /// What failed.
        problem: String,
    },
    /// The database turned this replica away for how it is configured: a wrong password, a role
    /// or database that does not exist, a connection TLS or pg_hba.conf does not allow.
    #[error("the shared store (PostgreSQL at {at}) turned this replica away: {problem}; {fix}")]
    Misconfigured {
        /// Where the database is.
        at: String,
        /// What the database (or the connection) said.
        problem: String,
        /// What to change.
        fix: &'static str,
    },
    /// The database refused a statement (a bug, or a schema changed by hand).
    #[error("the shared store (PostgreSQL at {at}) refused a statement: {problem}")]
    Refused {
        /// Where the database is.
        at: String,
        /// What it said.
        problem: String,
    },
    /// A capture operation refused (the set is full, no such sample).
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// A bundle's files could not be read, stored or fetched.
    #[error("bundle {version}: {problem}")]
    Bundle {
        /// The bundle's version.
        version: String,
        /// What failed.
        problem: String,
    },
    /// The database holds a schema newer than this server knows.
    #[error("the shared store's schema is at version {found}, newer than this server's {known}: upgrade this replica to the fleet's release")]
    NewerSchema {
        /// The database's version.
        found: i32,
        /// This server's newest.
        known: i32,
    },
}

/// One entry of the change log.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Change {
    /// Its number; the log is read in this order.
    pub seq: i64,
    /// What changed.
    pub kind: ChangeKind,
    /// What it names: a capture's id or a bundle's version.
    pub subject: String,
}

/// The kinds of change a replica follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ChangeKind {
    /// A capture was stored, with what it taught.
    CaptureAdded,
    /// A capture was deleted, and what it taught with it.
    CaptureDeleted,
    /// A bundle was put in service (or rolled back to).
    BundleActivated,
}

impl ChangeKind {
    fn as_str(self) -> &'static str {
        match self {
            Self::CaptureAdded => "capture_added",
            Self::CaptureDeleted => "capture_deleted",
            Self::BundleActivated => "bundle_activated",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        [Self::CaptureAdded, Self::CaptureDeleted, Self::BundleActivated].into_iter().find(|k| k.as_str() == s)
    }
}

/// Everything taught, as of one log entry: where a replica that starts (or was away) begins.
pub(crate) struct Snapshot {
    /// The last log entry it includes (0: none yet).
    pub seq: i64,
    /// Every stored capture's examples.
    pub examples: Vec<Example>,
    /// The bundle the fleet serves, if one was ever activated.
    pub active: Option<String>,
}

/// One file of a registered bundle.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub(crate) struct BundleFile {
    /// Its name in the bundle directory.
    pub path: String,
    /// Its SHA-256, hex: where its bytes are kept.
    pub sha256: String,
}

/// The PostgreSQL database behind a fleet.
pub struct Store {
    /// Connections for requests and the follower's reads.
    pool: Pool,
    /// How to open a connection of its own (the follower's LISTEN, a job's lock).
    config: tokio_postgres::Config,
    /// Host and port, for messages (never the password).
    at: String,
}

/// A fine-tuning job's hold on the fleet: the job lock, on a connection of its own that is
/// closed (and the lock with it) when this is dropped, or when the replica dies.
pub struct JobLease {
    /// The connection holding the lock.
    client: tokio_postgres::Client,
    /// Its driver, stopped with the lease.
    driver: tokio::task::JoinHandle<()>,
}

impl Drop for JobLease {
    fn drop(&mut self) {
        self.driver.abort();
    }
}

fn encode_patches(patches: &[Vec<f32>]) -> Vec<u8> {
    patches.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
}

fn decode_patches(bytes: &[u8], dim: usize) -> Vec<Vec<f32>> {
    let values: Vec<f32> = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    values.chunks(dim.max(1)).map(<[f32]>::to_vec).collect()
}

/// What PostgreSQL (or the connection) said: the server's severity, message, detail and
/// SQLSTATE where it answered, else the error and its causes.
fn said(e: &tokio_postgres::Error) -> String {
    if let Some(db) = e.as_db_error() {
        return format!("{db} (SQLSTATE {})", db.code().code());
    }
    let mut out = e.to_string();
    let mut source = std::error::Error::source(e);
    while let Some(s) = source {
        out = format!("{out}: {s}");
        source = s.source();
    }
    out
}

/// What to change when the error is the database turning this configuration away.
fn misconfiguration(e: &tokio_postgres::Error) -> Option<&'static str> {
    let code = e.code().map(|c| c.code());
    match code {
        Some("28P01") => Some("the role in ZSG_DATABASE_URL does not exist or has another password (PostgreSQL does not say which): fix the URL, or create the role (createuser --pwprompt) or set its password (ALTER ROLE ... PASSWORD)"),
        Some("3D000") => Some("the database named in ZSG_DATABASE_URL does not exist: create it (createdb -O <role> <name>) or fix the name"),
        Some(c) if c.starts_with("28") => {
            Some("the role in ZSG_DATABASE_URL may not connect from here: create the role (createuser), or let pg_hba.conf accept it from this host (with or without TLS, as the server requires)")
        }
        Some("42501") => Some("the role lacks a privilege the shared store needs: make it the owner of the database (ALTER DATABASE ... OWNER TO <role>)"),
        None if said(e).contains("TLS") => Some("this server connects without TLS: set sslmode=disable (or prefer) in ZSG_DATABASE_URL and let pg_hba.conf accept plain connections from the replicas"),
        _ => None,
    }
}

impl Store {
    /// A store over the database at `url` (`postgres://user:password@host:port/db`); connects
    /// when first used.
    pub fn new(url: &str) -> Result<Self, String> {
        let mut config: tokio_postgres::Config = url.parse().map_err(|e| format!("ZSG_DATABASE_URL is not a PostgreSQL URL (postgres://user:password@host:port/database): {e}"))?;
        config.connect_timeout(CONNECT_TIMEOUT);
        config.application_name("zsg-serve");
        let at = Self::describe(&config);
        let manager = Manager::from_config(config.clone(), NoTls, ManagerConfig { recycling_method: RecyclingMethod::Fast });
        let pool = Pool::builder(manager)
            .max_size(8)
            .wait_timeout(Some(CONNECT_TIMEOUT))
            .create_timeout(Some(CONNECT_TIMEOUT))
            .recycle_timeout(Some(CONNECT_TIMEOUT))
            .runtime(Runtime::Tokio1)
            .build()
            .map_err(|e| format!("cannot make the database pool: {e}"))?;
        Ok(Self { pool, config, at })
    }

    fn describe(c: &tokio_postgres::Config) -> String {
        let host = c.get_hosts().first().map_or_else(String::new, |h| match h {
            tokio_postgres::config::Host::Tcp(h) => h.clone(),
            tokio_postgres::config::Host::Unix(p) => p.display().to_string(),
        });
        let port = c.get_ports().first().copied().unwrap_or(5432);
        format!("{host}:{port}/{}", c.get_dbname().unwrap_or_default())
    }

    /// Where the database is, for messages.
    pub fn at(&self) -> &str {
        &self.at
    }

    fn away(&self, e: impl std::fmt::Display) -> StoreError {
        StoreError::Unreachable { at: self.at.clone(), problem: e.to_string() }
    }

    fn refused(&self, e: impl std::fmt::Display) -> StoreError {
        StoreError::Refused { at: self.at.clone(), problem: e.to_string() }
    }

    /// A failed statement or connection: the database turning this replica's configuration away,
    /// away itself (a connection error, a shutdown), or refusing the statement.
    fn sql(&self, e: tokio_postgres::Error) -> StoreError {
        let problem = said(&e);
        if let Some(fix) = misconfiguration(&e) {
            return StoreError::Misconfigured { at: self.at.clone(), problem, fix };
        }
        match e.code().map(|c| c.code()) {
            // SQLSTATE classes 08 (connection), 53 (resources), 57 (operator intervention: a shutdown).
            Some(c) if !["08", "53", "57"].iter().any(|class| c.starts_with(class)) => self.refused(problem),
            _ => self.away(problem),
        }
    }

    /// A pooled connection; making one fails as connecting does (so a wrong password says so).
    async fn client(&self) -> Result<deadpool_postgres::Object, StoreError> {
        self.pool.get().await.map_err(|e| match e {
            deadpool_postgres::PoolError::Backend(e) => self.sql(e),
            other => self.away(other),
        })
    }

    /// A connection of its own, with its messages (notifications) sent to `messages`.
    pub(crate) async fn connect_listening(
        &self,
        messages: tokio::sync::mpsc::UnboundedSender<tokio_postgres::Notification>,
    ) -> Result<(tokio_postgres::Client, tokio::task::JoinHandle<()>), StoreError> {
        let (client, mut connection) = self.config.connect(NoTls).await.map_err(|e| self.sql(e))?;
        let driver = tokio::spawn(async move {
            let mut stream = futures::stream::poll_fn(move |cx| connection.poll_message(cx));
            while let Some(Ok(message)) = futures::StreamExt::next(&mut stream).await {
                if let tokio_postgres::AsyncMessage::Notification(n) = message {
                    let _ = messages.send(n);
                }
            }
        });
        Ok((client, driver))
    }

    /// Brings the schema up to date (one replica at a time, under the migration lock).
    pub(crate) async fn migrate(&self) -> Result<(), StoreError> {
        let mut c = self.client().await?;
        let tx = c.transaction().await.map_err(|e| self.sql(e))?;
        tx.execute("SELECT pg_advisory_xact_lock($1)", &[&MIGRATE_LOCK]).await.map_err(|e| self.sql(e))?;
        tx.batch_execute("CREATE TABLE IF NOT EXISTS zsg_migrations (version integer PRIMARY KEY, applied_at timestamptz NOT NULL DEFAULT now())").await.map_err(|e| self.sql(e))?;
        let row = tx.query_one("SELECT coalesce(max(version), 0) FROM zsg_migrations", &[]).await.map_err(|e| self.sql(e))?;
        let found: i32 = row.get(0);
        let known = MIGRATIONS.last().map_or(0, |m| m.0);
        if found > known {
            return Err(StoreError::NewerSchema { found, known });
        }
        for (version, sql) in MIGRATIONS.iter().filter(|m| m.0 > found) {
            tx.batch_execute(sql).await.map_err(|e| self.away(format!("migration {version}: {e}")))?;
            tx.execute("INSERT INTO zsg_migrations (version) VALUES ($1)", &[version]).await.map_err(|e| self.sql(e))?;
            tracing::info!(version, "shared store migrated");
        }
        tx.commit().await.map_err(|e| self.sql(e))
    }

    /// Appends a change to the log inside `tx` (which holds the change lock) and announces it.
    async fn log(&self, tx: &tokio_postgres::Transaction<'_>, kind: ChangeKind, subject: &str, replica: &str) -> Result<i64, StoreError> {
        let row = tx.query_one("INSERT INTO zsg_changes (kind, subject, replica) VALUES ($1, $2, $3) RETURNING seq", &[&kind.as_str(), &subject, &replica]).await.map_err(|e| self.sql(e))?;
        let seq: i64 = row.get(0);
        tx.execute("SELECT pg_notify($1, $2)", &[&CHANNEL, &seq.to_string()]).await.map_err(|e| self.sql(e))?;
        Ok(seq)
    }

    /// Stores a capture with the examples it taught (their source set to its id), within
    /// `limits`, and logs it: all of it or nothing. Returns its record.
    pub(crate) async fn add_capture(&self, mut capture: NewCapture, mut examples: Vec<Example>, limits: CaptureLimits, sent_by: &str, replica: &str) -> Result<(Sample, Vec<Example>), StoreError> {
        let mut c = self.client().await?;
        let tx = c.transaction().await.map_err(|e| self.sql(e))?;
        tx.execute("SELECT pg_advisory_xact_lock($1)", &[&CHANGE_LOCK]).await.map_err(|e| self.sql(e))?;
        let row = tx.query_one("SELECT count(*), coalesce(sum(octet_length(rgb) + coalesce(octet_length(depth), 0)), 0)::bigint FROM zsg_captures", &[]).await.map_err(|e| self.sql(e))?;
        let (count, bytes): (i64, i64) = (row.get(0), row.get(1));
        let size = (capture.rgb.len() + capture.depth_png.as_ref().map_or(0, Vec::len)) as u64;
        crate::capture::check_room(limits, count as usize, bytes as u64, size)?;
        let n: i64 = tx.query_one("SELECT nextval('zsg_capture_numbers')", &[]).await.map_err(|e| self.sql(e))?.get(0);
        let id = crate::capture::id_of(n as u64);
        let sample = capture.record(id.clone());
        let (rgb, depth) = (std::mem::take(&mut capture.rgb), capture.depth_png.take());
        let record = serde_json::to_value(&sample).map_err(|e| self.refused(e))?;
        tx.execute("INSERT INTO zsg_captures (id, record, rgb, depth, sent_by, replica) VALUES ($1, $2, $3, $4, $5, $6)", &[&id, &record, &rgb, &depth, &sent_by, &replica])
            .await
            .map_err(|e| self.sql(e))?;
        for (ord, e) in examples.iter_mut().enumerate() {
            e.source = id.clone();
            let (ord, dim) = (ord as i32, e.patches.first().map_or(0, Vec::len) as i32);
            tx.execute("INSERT INTO zsg_examples (capture_id, ord, noun, also, dim, patches) VALUES ($1, $2, $3, $4, $5, $6)", &[&id, &ord, &e.noun, &e.also, &dim, &encode_patches(&e.patches)])
                .await
                .map_err(|e| self.sql(e))?;
        }
        self.log(&tx, ChangeKind::CaptureAdded, &id, replica).await?;
        tx.commit().await.map_err(|e| self.sql(e))?;
        Ok((sample, examples))
    }

    /// Deletes a capture and what it taught, and logs it.
    pub(crate) async fn delete_capture(&self, id: &str, replica: &str) -> Result<(), StoreError> {
        let mut c = self.client().await?;
        let tx = c.transaction().await.map_err(|e| self.sql(e))?;
        tx.execute("SELECT pg_advisory_xact_lock($1)", &[&CHANGE_LOCK]).await.map_err(|e| self.sql(e))?;
        if tx.execute("DELETE FROM zsg_captures WHERE id = $1", &[&id]).await.map_err(|e| self.sql(e))? == 0 {
            return Err(CaptureError::NoSuchSample(id.to_string()).into());
        }
        self.log(&tx, ChangeKind::CaptureDeleted, id, replica).await?;
        tx.commit().await.map_err(|e| self.sql(e))
    }

    fn record(&self, v: serde_json::Value) -> Result<Sample, StoreError> {
        serde_json::from_value(v).map_err(|e| self.refused(format!("a stored record does not read: {e}")))
    }

    /// Every capture's record, oldest first, and the bytes of their frames.
    pub(crate) async fn list_captures(&self) -> Result<(Vec<Sample>, u64), StoreError> {
        let c = self.client().await?;
        let rows = c.query("SELECT record, octet_length(rgb) + coalesce(octet_length(depth), 0) FROM zsg_captures ORDER BY id", &[]).await.map_err(|e| self.sql(e))?;
        let bytes = rows.iter().map(|r| r.get::<_, i32>(1) as u64).sum();
        let samples = rows.into_iter().map(|r| self.record(r.get(0))).collect::<Result<_, _>>()?;
        Ok((samples, bytes))
    }

    /// One capture's record.
    pub(crate) async fn capture(&self, id: &str) -> Result<Sample, StoreError> {
        let c = self.client().await?;
        let row = c.query_opt("SELECT record FROM zsg_captures WHERE id = $1", &[&id]).await.map_err(|e| self.sql(e))?;
        self.record(row.ok_or_else(|| CaptureError::NoSuchSample(id.to_string()))?.get(0))
    }

    /// One capture's frame as sent, and its record.
    pub(crate) async fn capture_image(&self, id: &str) -> Result<(Vec<u8>, Sample), StoreError> {
        let c = self.client().await?;
        let row = c.query_opt("SELECT rgb, record FROM zsg_captures WHERE id = $1", &[&id]).await.map_err(|e| self.sql(e))?;
        let row = row.ok_or_else(|| CaptureError::NoSuchSample(id.to_string()))?;
        Ok((row.get(0), self.record(row.get(1))?))
    }

    /// Writes every capture into `dir` as a dataset directory (the fine-tuning job's input);
    /// returns how many.
    pub(crate) async fn export_captures(&self, dir: &Path) -> Result<usize, StoreError> {
        let c = self.client().await?;
        let rows = c.query("SELECT record, rgb, depth FROM zsg_captures ORDER BY id", &[]).await.map_err(|e| self.sql(e))?;
        let mut records = Vec::with_capacity(rows.len());
        let mut files = Vec::new();
        for r in rows {
            let s = self.record(r.get(0))?;
            files.push((s.image.clone(), r.get::<_, Vec<u8>>(1)));
            if let (Some(rel), Some(d)) = (s.depth.clone(), r.get::<_, Option<Vec<u8>>>(2)) {
                files.push((rel, d));
            }
            records.push(s);
        }
        let dir = dir.to_path_buf();
        let n = records.len();
        tokio::task::spawn_blocking(move || crate::capture::write_dataset(&dir, &records, &files))
            .await
            .map_err(|e| self.refused(e))?
            .map_err(|e| StoreError::Capture(CaptureError::Io { dir: String::new(), problem: e.to_string() }))?;
        Ok(n)
    }

    /// The log after `seq`, oldest first.
    pub(crate) async fn changes_after(&self, seq: i64) -> Result<Vec<Change>, StoreError> {
        let c = self.client().await?;
        let rows = c.query("SELECT seq, kind, subject FROM zsg_changes WHERE seq > $1 ORDER BY seq", &[&seq]).await.map_err(|e| self.sql(e))?;
        Ok(rows.iter().filter_map(|r| Some(Change { seq: r.get(0), kind: ChangeKind::parse(r.get(1))?, subject: r.get(2) })).collect())
    }

    fn example_rows(rows: Vec<tokio_postgres::Row>) -> Vec<Example> {
        rows.into_iter()
            .map(|r| {
                let dim: i32 = r.get(3);
                Example { source: r.get(0), noun: r.get(1), also: r.get(2), patches: decode_patches(&r.get::<_, Vec<u8>>(4), dim as usize) }
            })
            .collect()
    }

    /// What one capture taught (none once it is deleted).
    pub(crate) async fn examples_of(&self, id: &str) -> Result<Vec<Example>, StoreError> {
        let c = self.client().await?;
        let rows = c.query("SELECT capture_id, noun, also, dim, patches FROM zsg_examples WHERE capture_id = $1 ORDER BY ord", &[&id]).await.map_err(|e| self.sql(e))?;
        Ok(Self::example_rows(rows))
    }

    /// Everything taught and the fleet's bundle, as of the newest log entry, read in one
    /// consistent view.
    pub(crate) async fn snapshot(&self) -> Result<Snapshot, StoreError> {
        let mut c = self.client().await?;
        let tx = c.build_transaction().isolation_level(tokio_postgres::IsolationLevel::RepeatableRead).read_only(true).start().await.map_err(|e| self.sql(e))?;
        let seq: i64 = tx.query_one("SELECT coalesce(max(seq), 0) FROM zsg_changes", &[]).await.map_err(|e| self.sql(e))?.get(0);
        let rows = tx.query("SELECT capture_id, noun, also, dim, patches FROM zsg_examples ORDER BY capture_id, ord", &[]).await.map_err(|e| self.sql(e))?;
        let active = tx.query_opt("SELECT version FROM zsg_activations ORDER BY seq DESC LIMIT 1", &[]).await.map_err(|e| self.sql(e))?.map(|r| r.get(0));
        tx.commit().await.map_err(|e| self.sql(e))?;
        Ok(Snapshot { seq, examples: Self::example_rows(rows), active })
    }

    /// Stores a bundle's files (those not stored already) and registers it under `version`.
    pub(crate) async fn register_bundle(&self, version: &str, files: Vec<(BundleFile, std::path::PathBuf)>, replica: &str) -> Result<(), StoreError> {
        let c = self.client().await?;
        if c.query_opt("SELECT 1 FROM zsg_bundles WHERE version = $1", &[&version]).await.map_err(|e| self.sql(e))?.is_some() {
            return Ok(());
        }
        for (f, path) in &files {
            if c.query_opt("SELECT 1 FROM zsg_blobs WHERE sha256 = $1", &[&f.sha256]).await.map_err(|e| self.sql(e))?.is_none() {
                let bytes = tokio::fs::read(path).await.map_err(|e| StoreError::Bundle { version: version.into(), problem: format!("cannot read {}: {e}", path.display()) })?;
                c.execute("INSERT INTO zsg_blobs (sha256, bytes) VALUES ($1, $2) ON CONFLICT DO NOTHING", &[&f.sha256, &bytes]).await.map_err(|e| self.sql(e))?;
            }
        }
        let listed = serde_json::to_value(files.iter().map(|(f, _)| f).collect::<Vec<_>>()).map_err(|e| self.refused(e))?;
        c.execute("INSERT INTO zsg_bundles (version, files, replica) VALUES ($1, $2, $3) ON CONFLICT DO NOTHING", &[&version, &listed, &replica]).await.map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// Whether `version` is registered.
    pub(crate) async fn has_bundle(&self, version: &str) -> Result<bool, StoreError> {
        let c = self.client().await?;
        Ok(c.query_opt("SELECT 1 FROM zsg_bundles WHERE version = $1", &[&version]).await.map_err(|e| self.sql(e))?.is_some())
    }

    /// A registered bundle's files.
    pub(crate) async fn bundle_files(&self, version: &str) -> Result<Vec<BundleFile>, StoreError> {
        let c = self.client().await?;
        let row = c.query_opt("SELECT files FROM zsg_bundles WHERE version = $1", &[&version]).await.map_err(|e| self.sql(e))?;
        let row = row.ok_or_else(|| StoreError::Bundle { version: version.into(), problem: "not registered in the shared store".into() })?;
        serde_json::from_value(row.get(0)).map_err(|e| StoreError::Bundle { version: version.into(), problem: format!("its file list does not read: {e}") })
    }

    /// One stored file's bytes.
    pub(crate) async fn blob(&self, sha256: &str) -> Result<Vec<u8>, StoreError> {
        let c = self.client().await?;
        let row = c.query_opt("SELECT bytes FROM zsg_blobs WHERE sha256 = $1", &[&sha256]).await.map_err(|e| self.sql(e))?;
        Ok(row.ok_or_else(|| StoreError::Bundle { version: String::new(), problem: format!("file {sha256} is not stored") })?.get(0))
    }

    /// The bundles the fleet served, newest activation first (at most `n`).
    pub(crate) async fn activations(&self, n: i64) -> Result<Vec<String>, StoreError> {
        let c = self.client().await?;
        let rows = c.query("SELECT version FROM zsg_activations ORDER BY seq DESC LIMIT $1", &[&n]).await.map_err(|e| self.sql(e))?;
        Ok(rows.iter().map(|r| r.get(0)).collect())
    }

    /// Puts a registered bundle in service for the fleet, and logs it.
    pub(crate) async fn activate(&self, version: &str, rollback: bool, replica: &str) -> Result<(), StoreError> {
        let mut c = self.client().await?;
        let tx = c.transaction().await.map_err(|e| self.sql(e))?;
        tx.execute("SELECT pg_advisory_xact_lock($1)", &[&CHANGE_LOCK]).await.map_err(|e| self.sql(e))?;
        let action = if rollback { "rollback" } else { "activate" };
        tx.execute("INSERT INTO zsg_activations (version, action, replica) VALUES ($1, $2, $3)", &[&version, &action, &replica]).await.map_err(|e| self.sql(e))?;
        self.log(&tx, ChangeKind::BundleActivated, version, replica).await?;
        tx.commit().await.map_err(|e| self.sql(e))
    }

    /// The fleet's job lock, if no other replica holds it; records who took it.
    pub(crate) async fn lease_job(&self, replica: &str) -> Result<Result<JobLease, String>, StoreError> {
        let (client, driver) = self.connect_listening(tokio::sync::mpsc::unbounded_channel().0).await?;
        let lease = JobLease { client, driver };
        let got: bool = lease.client.query_one("SELECT pg_try_advisory_lock($1)", &[&JOB_LOCK]).await.map_err(|e| self.sql(e))?.get(0);
        if !got {
            let c = self.client().await?;
            let who = c.query_opt("SELECT replica, started_at::text FROM zsg_jobs ORDER BY id DESC LIMIT 1", &[]).await.map_err(|e| self.sql(e))?;
            return Ok(Err(who.map_or_else(|| "another replica".to_string(), |r| format!("replica {} (since {})", r.get::<_, String>(0), r.get::<_, String>(1)))));
        }
        lease.client.execute("INSERT INTO zsg_jobs (replica) VALUES ($1)", &[&replica]).await.map_err(|e| self.sql(e))?;
        Ok(Ok(lease))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patches_survive_their_encoding() {
        let p = vec![vec![0.5, -1.25, 3.0], vec![1e-7, 0.0, -0.0]];
        assert_eq!(decode_patches(&encode_patches(&p), 3), p);
    }

    #[test]
    fn every_change_kind_reads_back_from_its_name() {
        for k in [ChangeKind::CaptureAdded, ChangeKind::CaptureDeleted, ChangeKind::BundleActivated] {
            assert_eq!(ChangeKind::parse(k.as_str()), Some(k));
        }
        assert_eq!(ChangeKind::parse("table_dropped"), None);
    }

    #[test]
    fn a_url_that_is_not_postgres_is_refused_naming_the_setting() {
        let e = Store::new("mysql//nope").err().unwrap();
        assert!(e.contains("ZSG_DATABASE_URL"), "{e}");
        let s = Store::new("postgres://zsg:secret@db.example:6543/fleet").unwrap();
        assert_eq!(s.at(), "db.example:6543/fleet");
    }
}
