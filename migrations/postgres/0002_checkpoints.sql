-- The latest checkpoint of a job's run (mpflow_solver::run::checkpoint
-- bytes), written every --checkpoint-interval seconds by the server holding
-- its lease; a job re-claimed after its server died resumes from it. One row
-- per job at most, dropped when the job reaches a final state.
CREATE TABLE job_checkpoints (
    job_id   BIGINT PRIMARY KEY REFERENCES jobs (id),
    data     BYTEA  NOT NULL,
    saved_ms BIGINT NOT NULL
);

CREATE FUNCTION mpflow_checkpoints_end() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF NEW.state IN ('SUCCEEDED', 'FAILED', 'CANCELLED') THEN
        DELETE FROM job_checkpoints WHERE job_id = NEW.id;
    END IF;
    RETURN NULL;
END $$;

CREATE TRIGGER jobs_checkpoints_end AFTER UPDATE OF state ON jobs
FOR EACH ROW EXECUTE FUNCTION mpflow_checkpoints_end();
