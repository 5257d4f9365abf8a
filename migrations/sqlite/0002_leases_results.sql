-- Many servers on one queue, results in the database.
-- The lease of a running job: the server holding it (its --server-id) and
-- until when (ms since the Unix epoch). The holder renews it by a heartbeat;
-- any server re-queues a RUNNING job whose lease has expired.
ALTER TABLE jobs ADD COLUMN owner TEXT;
ALTER TABLE jobs ADD COLUMN lease_until_ms INTEGER;
-- Latest progress of a running job (an encoded mpflow.v1.Progress), for
-- watchers on other servers.
ALTER TABLE jobs ADD COLUMN progress BLOB;
-- The run report (JSON) of a SUCCEEDED job; rows written by earlier versions
-- have result_path instead.
ALTER TABLE jobs ADD COLUMN report_json TEXT;

CREATE INDEX jobs_lease ON jobs (state, lease_until_ms);
CREATE INDEX jobs_owner ON jobs (owner, state);

-- Section profiles of the current run (encoded mpflow.v1.SectionProfile), in order.
CREATE TABLE job_profiles (
    job_id  INTEGER NOT NULL REFERENCES jobs (id),
    seq     INTEGER NOT NULL,
    profile BLOB    NOT NULL,
    PRIMARY KEY (job_id, seq)
);

-- Every start of a job, written by the database itself (triggers below), so
-- no code path can forget one: which server, when, and how the run ended
-- (the state the job left RUNNING for; NULL while it runs).
CREATE TABLE runs (
    id         INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id     INTEGER NOT NULL REFERENCES jobs (id),
    attempt    INTEGER NOT NULL,
    owner      TEXT,
    started_ms INTEGER NOT NULL,
    ended_ms   INTEGER,
    outcome    TEXT
);
CREATE INDEX runs_job ON runs (job_id, id);

CREATE TRIGGER runs_start AFTER UPDATE OF state ON jobs
WHEN NEW.state = 'RUNNING' AND OLD.state <> 'RUNNING'
BEGIN
    INSERT INTO runs (job_id, attempt, owner, started_ms)
    VALUES (NEW.id, NEW.attempts, NEW.owner, COALESCE(NEW.started_ms, 0));
    DELETE FROM job_profiles WHERE job_id = NEW.id;
END;

CREATE TRIGGER runs_end AFTER UPDATE OF state ON jobs
WHEN OLD.state = 'RUNNING' AND NEW.state <> 'RUNNING'
BEGIN
    UPDATE runs SET outcome = NEW.state,
                    ended_ms = CAST((julianday('now') - 2440587.5) * 86400000 AS INTEGER)
    WHERE job_id = NEW.id AND outcome IS NULL;
END;
