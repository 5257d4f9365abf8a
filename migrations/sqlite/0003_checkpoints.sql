-- The latest checkpoint of a job's run (mpflow_solver::run::checkpoint
-- bytes), written every --checkpoint-interval seconds by the server holding
-- its lease; a job re-claimed after its server died resumes from it. One row
-- per job at most, dropped when the job reaches a final state.
CREATE TABLE job_checkpoints (
    job_id   INTEGER PRIMARY KEY REFERENCES jobs (id),
    data     BLOB    NOT NULL,
    saved_ms INTEGER NOT NULL
);

CREATE TRIGGER checkpoints_end AFTER UPDATE OF state ON jobs
WHEN NEW.state IN ('SUCCEEDED', 'FAILED', 'CANCELLED')
BEGIN
    DELETE FROM job_checkpoints WHERE job_id = NEW.id;
END;
