-- Jobs of the mpflow service: one row per submitted case.
-- States: QUEUED -> RUNNING -> SUCCEEDED | FAILED | CANCELLED.
CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    state            TEXT    NOT NULL DEFAULT 'QUEUED'
                     CHECK (state IN ('QUEUED', 'RUNNING', 'SUCCEEDED', 'FAILED', 'CANCELLED')),
    case_name        TEXT    NOT NULL,
    -- How the case was given: "preset NAME", "scene_toml" or "scene".
    source           TEXT    NOT NULL,
    -- The overrides as submitted (JSON array of strings).
    overrides        TEXT    NOT NULL DEFAULT '[]',
    -- The resolved scene the worker runs (TOML).
    scene_toml       TEXT    NOT NULL,
    priority         INTEGER NOT NULL DEFAULT 0,
    idempotency_key  TEXT    UNIQUE,
    -- Times a worker started this job; a crash mid-run counts, a graceful stop does not.
    attempts         INTEGER NOT NULL DEFAULT 0,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    error            TEXT,
    planned_steps    INTEGER NOT NULL DEFAULT 0,
    planned_peak     INTEGER NOT NULL DEFAULT 0,
    created_ms       INTEGER NOT NULL,
    started_ms       INTEGER,
    finished_ms      INTEGER,
    -- Run report (JSON) of a SUCCEEDED job: a file under the data directory, relative to it.
    result_path      TEXT
);

-- The claim query: the best queued job.
CREATE INDEX jobs_queue ON jobs (state, priority DESC, id);
