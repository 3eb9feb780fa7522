-- The shared store of a fleet of replicas (ZSG_DATABASE_URL): captures with what they taught,
-- the registry of bundles, and the log of changes every replica follows. Applied once, in order,
-- by the first replica that finds it missing (src/fleet/store.rs); never edited once released:
-- a later change is a new numbered file.

-- Captures: the dataset record (docs/dataset.md), the frame and depth as sent, and who sent it.
CREATE SEQUENCE zsg_capture_numbers;
CREATE TABLE zsg_captures (
    id          text PRIMARY KEY,
    record      jsonb NOT NULL,
    rgb         bytea NOT NULL,
    depth       bytea,
    sent_by     text NOT NULL,
    replica     text NOT NULL,
    created_at  timestamptz NOT NULL DEFAULT now()
);

-- What each capture taught the prototype bank: one row per box, its patch tokens as
-- little-endian f32 (dim values each), gone with the capture.
CREATE TABLE zsg_examples (
    capture_id  text NOT NULL REFERENCES zsg_captures (id) ON DELETE CASCADE,
    ord         integer NOT NULL,
    noun        text NOT NULL,
    also        text[] NOT NULL,
    dim         integer NOT NULL,
    patches     bytea NOT NULL,
    PRIMARY KEY (capture_id, ord)
);

-- Bundles: each file stored once by its SHA-256, a bundle a list of (path, sha256).
CREATE TABLE zsg_blobs (
    sha256      text PRIMARY KEY,
    bytes       bytea NOT NULL
);
CREATE TABLE zsg_bundles (
    version     text PRIMARY KEY,
    files       jsonb NOT NULL,
    replica     text NOT NULL,
    created_at  timestamptz NOT NULL DEFAULT now()
);
-- Which bundle the fleet serves: the newest row; rollback goes to the one before.
CREATE TABLE zsg_activations (
    seq         bigserial PRIMARY KEY,
    version     text NOT NULL REFERENCES zsg_bundles (version),
    action      text NOT NULL CHECK (action IN ('activate', 'rollback')),
    replica     text NOT NULL,
    at          timestamptz NOT NULL DEFAULT now()
);

-- Who started each fine-tuning job (one runs at a time: an advisory lock its replica holds).
CREATE TABLE zsg_jobs (
    id          bigserial PRIMARY KEY,
    replica     text NOT NULL,
    started_at  timestamptz NOT NULL DEFAULT now()
);

-- The log every replica follows: written in the transaction of the change it names (under one
-- advisory lock, so that sequence numbers commit in order), announced by NOTIFY zsg_changes.
CREATE TABLE zsg_changes (
    seq         bigserial PRIMARY KEY,
    kind        text NOT NULL CHECK (kind IN ('capture_added', 'capture_deleted', 'bundle_activated')),
    subject     text NOT NULL,
    replica     text NOT NULL,
    at          timestamptz NOT NULL DEFAULT now()
);
