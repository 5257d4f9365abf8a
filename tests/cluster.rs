//! Several real `mpflow serve` processes (the built binary, on loopback
//! ports) sharing one queue: three on one PostgreSQL database (skipped with a
//! notice unless `MPFLOW_TEST_PG` names a server; `.ci/run` starts one), and
//! two on one SQLite file.
//!
//! "No job runs twice" is read from the database itself: the `runs` table,
//! which the schema's triggers fill on every start and end of a run, must
//! show exactly one SUCCEEDED run per job, and any other run of it must be one
//! that the killed server held when it died.
//!
//! Leases are 2 s, so a dead server's job moves on within seconds.

use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use mpflow::server::proto::simulations_client::SimulationsClient;
use mpflow::server::proto::{self as pb, job_event::Event, JobState};
use mpflow::server::store::{Database, Store};
use tonic::transport::Channel;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;

type Client = SimulationsClient<Channel>;

/// A server process.
struct Node {
    id: String,
    child: std::process::Child,
    addr: SocketAddr,
    log: std::path::PathBuf,
}

impl Node {
    fn spawn(id: &str, db: &str, dir: &Path) -> Node {
        Node::spawn_with(id, db, dir, &[])
    }

    /// A server with more flags.
    fn spawn_with(id: &str, db: &str, dir: &Path, extra: &[&str]) -> Node {
        let addr = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
        let log_path = dir.join(format!("{id}.log"));
        let log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path).unwrap();
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_mpflow"))
            .args(["serve", "--listen", &addr.to_string(), "--threads", "1", "--lease-seconds", "2"])
            .args(["--server-id", id, "--db", db, "--progress-interval-ms", "100"])
            .args(extra)
            .arg("--data-dir")
            .arg(dir.join(format!("data-{id}")))
            .env("MPFLOW_LOG", "info")
            .stdout(std::process::Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap();
        Node { id: id.into(), child, addr, log: log_path }
    }

    /// A client, once the server reports SERVING on its health service.
    /// (The port accepts connections as soon as it is bound, before the
    /// database is open, so a connection alone does not say the server is up.)
    async fn client(&mut self) -> Client {
        let deadline = Instant::now() + Duration::from_secs(30);
        let url = format!("http://{}", self.addr);
        loop {
            let serving = async {
                let channel = Channel::from_shared(url.clone()).ok()?.connect().await.ok()?;
                let mut health = HealthClient::new(channel);
                let check = health.check(HealthCheckRequest { service: "mpflow.v1.Simulations".into() }).await.ok()?;
                (check.into_inner().status() == ServingStatus::Serving).then_some(())?;
                SimulationsClient::connect(url.clone()).await.ok()
            };
            if let Some(c) = serving.await {
                return c;
            }
            if Instant::now() > deadline || self.child.try_wait().ok().flatten().is_some() {
                let log = std::fs::read_to_string(&self.log).unwrap_or_default();
                let tail: Vec<_> = log.lines().rev().take(20).collect();
                panic!(
                    "server {} is not serving; exit status {:?}; the end of its log:\n{}",
                    self.id,
                    self.child.try_wait(),
                    tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    fn kill(&mut self) {
        self.child.kill().unwrap(); // SIGKILL: no chance to clean up
        self.child.wait().unwrap();
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn preset(name: &str, overrides: &[&str]) -> pb::CaseSpec {
    pb::CaseSpec {
        source: Some(pb::case_spec::Source::Preset(name.into())),
        overrides: overrides.iter().map(|s| s.to_string()).collect(),
    }
}

fn submit(case: pb::CaseSpec) -> pb::SubmitCaseRequest {
    pb::SubmitCaseRequest { case: Some(case), ..Default::default() }
}

/// A few milliseconds of work.
fn quick() -> pb::CaseSpec {
    preset("hydrostatic-column", &["mesh.cell=0.02", "time.end=0.02"])
}

/// About a second on one busy core, with section profiles at t = 0.5, 1, 1.5 and 2 s.
fn medium() -> pb::CaseSpec {
    preset("free-overfall", &["mesh.cell=0.03", "time.end=5"])
}

/// Two seconds or so: long enough to be caught running.
fn long_enough_to_kill() -> pb::CaseSpec {
    preset("free-overfall", &["mesh.cell=0.03", "time.end=12"])
}

/// Runs for a minute or more unless stopped.
fn long() -> pb::CaseSpec {
    preset("free-overfall", &[])
}

fn state(j: &pb::Job) -> JobState {
    JobState::try_from(j.state).unwrap()
}

fn is_final(s: JobState) -> bool {
    matches!(s, JobState::Succeeded | JobState::Failed | JobState::Cancelled)
}

async fn get(c: &mut Client, id: &str) -> pb::Job {
    c.get_job(pb::GetJobRequest { id: id.into() }).await.unwrap().into_inner()
}

/// Polls until the job runs; returns it (with the server running it).
async fn wait_running(c: &mut Client, id: &str) -> pb::Job {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let j = get(c, id).await;
        if state(&j) == JobState::Running && !j.server_id.is_empty() {
            return j;
        }
        assert!(!is_final(state(&j)) && Instant::now() < deadline, "job {id} did not start: {j:?}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

async fn wait_final(c: &mut Client, id: &str, within: Duration) -> pb::Job {
    let deadline = Instant::now() + within;
    loop {
        let j = get(c, id).await;
        if is_final(state(&j)) {
            return j;
        }
        assert!(Instant::now() < deadline, "job {id} still {:?}", state(&j));
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
}

fn wall_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_millis() as i64
}

/// Watches a job to its final event; returns the events and the wall time
/// (ms) at which the final one arrived.
async fn watch_to_end(c: &mut Client, id: &str) -> (Vec<Event>, i64) {
    let mut stream = c.watch_job(pb::WatchJobRequest { id: id.into() }).await.unwrap().into_inner();
    let mut events = Vec::new();
    let collect = async {
        while let Some(ev) = stream.message().await.unwrap() {
            let e = ev.event.expect("every event has a payload");
            let last = matches!(e, Event::Finished(_));
            events.push(e);
            if last {
                return wall_ms();
            }
        }
        panic!("the stream ended without a final event: {events:?}");
    };
    let at = tokio::time::timeout(Duration::from_secs(60), collect).await.expect("the job finishes");
    (events, at)
}

/// Every job ran to success exactly once; runs other than the successful one
/// were stopped by the death of `killed` (their owner) and re-queued.
async fn assert_each_ran_once(store: &Store, ids: &[String], killed: Option<&str>) -> usize {
    let mut rerun = 0;
    for id in ids {
        let n: i64 = id.parse().unwrap();
        let job = store.get(n).await.unwrap().unwrap();
        let runs = store.runs(n).await.unwrap();
        let ok = runs.iter().filter(|r| r.outcome.as_deref() == Some("SUCCEEDED")).count();
        assert_eq!(ok, 1, "job {id}: {runs:?}");
        assert_eq!(runs.len() as u32, job.attempts, "job {id}: one run per attempt: {runs:?}");
        assert_eq!(runs.last().unwrap().outcome.as_deref(), Some("SUCCEEDED"), "job {id}: {runs:?}");
        for r in &runs[..runs.len() - 1] {
            assert_eq!(r.owner.as_deref(), killed, "job {id}: only the killed server's runs are repeated: {runs:?}");
            assert_eq!(r.outcome.as_deref(), Some("QUEUED"), "job {id}: {runs:?}");
            rerun += 1;
        }
        assert!(store.report(n).await.unwrap().is_some(), "job {id} has its report in the store");
    }
    rerun
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_servers_share_one_postgres_queue() {
    let Ok(base) = std::env::var("MPFLOW_TEST_PG") else {
        eprintln!("three_servers_share_one_postgres_queue: skipped, MPFLOW_TEST_PG is not set (.ci/run sets it)");
        return;
    };
    let t0 = Instant::now();
    let url = mpflow::server::store::postgres::create_test_database(&base).await.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut nodes: Vec<Node> = ["A", "B", "C"].iter().map(|id| Node::spawn(id, &url, dir.path())).collect();
    let mut clients = Vec::new();
    for n in nodes.iter_mut() {
        clients.push(n.client().await);
    }
    let index = |nodes: &[Node], id: &str| nodes.iter().position(|n| n.id == id).unwrap();

    // A watcher on one server follows a job that another server runs (three
    // times, for the latency of its final event).
    let mut latencies = Vec::new();
    let mut watched = String::new();
    for round in 0..3 {
        let job = clients[round].submit_case(submit(medium())).await.unwrap().into_inner();
        let running = wait_running(&mut clients[round], &job.id).await;
        let runner = index(&nodes, &running.server_id);
        let watcher = (runner + 1 + round % 2) % 3;
        let (events, arrived_ms) = watch_to_end(&mut clients[watcher], &job.id).await;
        let finished = match events.last() {
            Some(Event::Finished(j)) => j.clone(),
            other => panic!("{other:?}"),
        };
        assert_eq!(state(&finished), JobState::Succeeded, "{}", finished.error);
        assert_eq!(finished.server_id, running.server_id);
        let progress = events.iter().filter(|e| matches!(e, Event::Progress(_))).count();
        let profiles = events.iter().filter(|e| matches!(e, Event::Profile(_))).count();
        let result = clients[runner].get_result(pb::GetResultRequest { id: job.id.clone() }).await.unwrap();
        assert!(progress >= 2, "progress events through the store: {progress}");
        assert_eq!(profiles, result.into_inner().sections.len(), "every section profile of the run, through the store");
        assert!(profiles >= 2);
        let jobs = events.iter().filter(|e| matches!(e, Event::Job(_))).count();
        assert_eq!(jobs, 1, "one state event: the job was running when the watch began");
        let at = finished.finished_at.unwrap();
        let latency_ms = arrived_ms - (at.seconds * 1000 + at.nanos as i64 / 1_000_000);
        eprintln!(
            "watch on {} of a job run by {}: {} events ({progress} progress, {profiles} profiles); \
             final event {latency_ms} ms after the job finished",
            nodes[watcher].id,
            nodes[runner].id,
            events.len()
        );
        assert!((0..2000).contains(&latency_ms), "cross-server watch latency {latency_ms} ms");
        latencies.push(latency_ms);
        watched = job.id;
    }
    eprintln!("cross-server watch latency of the final event (ms): {latencies:?}");
    let job = pb::Job { id: watched, ..Default::default() };

    // GetResult on every server.
    for c in clients.iter_mut() {
        let r = c.get_result(pb::GetResultRequest { id: job.id.clone() }).await.unwrap().into_inner();
        assert_eq!(r.case_name, "free-overfall");
        assert!(r.report_json.contains("\"case\":\"free-overfall\""));
    }

    // CancelJob on one server stops the run on another.
    let long_job = clients[1].submit_case(submit(long())).await.unwrap().into_inner();
    let running = wait_running(&mut clients[1], &long_job.id).await;
    let runner = index(&nodes, &running.server_id);
    let other = (runner + 1) % 3;
    let t_cancel = Instant::now();
    clients[other].cancel_job(pb::CancelJobRequest { id: long_job.id.clone() }).await.unwrap();
    let j = wait_final(&mut clients[other], &long_job.id, Duration::from_secs(10)).await;
    assert_eq!(state(&j), JobState::Cancelled, "{j:?}");
    eprintln!(
        "cancel on {} of a job run by {}: CANCELLED after {:.2} s",
        nodes[other].id,
        nodes[runner].id,
        t_cancel.elapsed().as_secs_f64()
    );

    // 100 short jobs submitted to the servers in turn; one server is killed
    // while it runs a job, and restarted, as the jobs go on.
    let mut ids = Vec::new();
    let mut victim = None;
    for i in 0..100 {
        let case = if i == 30 { long_enough_to_kill() } else { quick() };
        let id = clients[i % 3].submit_case(submit(case)).await.unwrap().into_inner().id;
        if i == 30 {
            victim = Some(id.clone());
        }
        ids.push(id);
        if i == 40 {
            break;
        }
    }
    let victim = victim.unwrap();
    let running = wait_running(&mut clients[0], &victim).await;
    let killed = index(&nodes, &running.server_id);
    let killed_id = nodes[killed].id.clone();
    nodes[killed].kill();
    let alive: Vec<usize> = (0..3).filter(|&k| k != killed).collect();
    for i in 41..70 {
        let c = &mut clients[alive[i % 2]];
        ids.push(c.submit_case(submit(quick())).await.unwrap().into_inner().id);
    }
    // Restarted under the same id: it re-queues the job it held at once.
    nodes[killed] = Node::spawn(&killed_id, &url, dir.path());
    clients[killed] = nodes[killed].client().await;
    for i in 70..100 {
        ids.push(clients[i % 3].submit_case(submit(quick())).await.unwrap().into_inner().id);
    }
    assert_eq!(ids.len(), 100);
    for (i, id) in ids.iter().enumerate() {
        let j = wait_final(&mut clients[i % 3], id, Duration::from_secs(60)).await;
        assert_eq!(state(&j), JobState::Succeeded, "job {id}: {}", j.error);
    }
    let v = get(&mut clients[0], &victim).await;
    assert_eq!(v.attempts, 2, "the killed run counts: {v:?}");
    // Results on every server.
    for (i, id) in ids.iter().enumerate() {
        let r = clients[(i + 1) % 3].get_result(pb::GetResultRequest { id: id.clone() }).await.unwrap().into_inner();
        assert!(r.steps > 0, "job {id}");
    }
    let store = Store::open(&Database::Postgres(url.clone())).await.unwrap();
    let rerun = assert_each_ran_once(&store, &ids, Some(&killed_id)).await;
    assert_eq!(rerun, 1, "only the killed server's job ran again");
    let all = clients[0]
        .list_jobs(pb::ListJobsRequest { state: JobState::Succeeded as i32, page_size: 500, ..Default::default() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(all.jobs.len(), 103, "none lost (the 100 and the three watched jobs)");
    let by_server = |s: &str| all.jobs.iter().filter(|j| j.server_id == s).count();
    eprintln!(
        "100 jobs on 3 servers, {killed_id} killed and restarted: A ran {}, B {}, C {}; {:.1} s in all",
        by_server("A"),
        by_server("B"),
        by_server("C"),
        t0.elapsed().as_secs_f64()
    );
    store.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_servers_share_one_sqlite_file() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("shared.db");
    let db_arg = db.to_str().unwrap().to_string();
    let mut nodes = [Node::spawn("one", &db_arg, dir.path()), Node::spawn("two", &db_arg, dir.path())];
    let mut clients = Vec::new();
    for n in nodes.iter_mut() {
        clients.push(n.client().await);
    }
    let mut ids = Vec::new();
    for i in 0..40 {
        let case = if i % 10 == 0 { preset("hydrostatic-column", &["mesh.cell=0.02", "time.end=1"]) } else { quick() };
        ids.push(clients[i % 2].submit_case(submit(case)).await.unwrap().into_inner().id);
    }
    for (i, id) in ids.iter().enumerate() {
        let j = wait_final(&mut clients[(i + 1) % 2], id, Duration::from_secs(60)).await;
        assert_eq!(state(&j), JobState::Succeeded, "job {id}: {}", j.error);
        assert_eq!(j.attempts, 1, "job {id}");
        clients[(i + 1) % 2].get_result(pb::GetResultRequest { id: id.clone() }).await.unwrap();
    }
    let store = Store::open(&Database::Sqlite(db)).await.unwrap();
    assert_eq!(assert_each_ran_once(&store, &ids, None).await, 0);
    let all =
        clients[0].list_jobs(pb::ListJobsRequest { page_size: 500, ..Default::default() }).await.unwrap().into_inner();
    let one = all.jobs.iter().filter(|j| j.server_id == "one").count();
    let two = all.jobs.iter().filter(|j| j.server_id == "two").count();
    assert_eq!(one + two, 40);
    eprintln!("40 jobs on two servers sharing one SQLite file: {one} ran on one, {two} on two");
    store.close().await;
}

/// The report JSON without what depends on the wall clock or on the resume.
fn comparable(json: &str) -> serde_json::Value {
    let mut r: serde_json::Value = serde_json::from_str(json).unwrap();
    for k in ["wall_seconds", "particle_steps_per_second", "resumed_from"] {
        r.as_object_mut().unwrap().remove(k);
    }
    r
}

/// A job checkpointed as it runs, whose server is SIGKILLed after 60 % of
/// its run, resumes from its last checkpoint on another server (not from
/// t = 0) and ends with the report of a job that ran uninterrupted: at the
/// same thread count, every number equal to the bit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_servers_job_resumes_from_its_checkpoint_elsewhere() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("shared.db");
    let db_arg = db.to_str().unwrap().to_string();
    let every = ["--checkpoint-interval", "0.2"];
    let case = || preset("free-overfall", &["mesh.cell=0.03", "time.end=4"]);
    let store = Store::open(&Database::Sqlite(db.clone())).await.unwrap();

    let mut a = Node::spawn_with("a", &db_arg, dir.path(), &every);
    let mut ca = a.client().await;
    let id = ca.submit_case(submit(case())).await.unwrap().into_inner().id;
    let job_id: i64 = id.parse().unwrap();
    wait_running(&mut ca, &id).await;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let j = get(&mut ca, &id).await;
        let p = j.progress.unwrap_or_default();
        if p.end_time > 0.0 && p.time >= 0.6 * p.end_time && store.checkpoint(job_id).await.unwrap().is_some() {
            break;
        }
        assert!(!is_final(state(&j)) && Instant::now() < deadline, "job {id} ended before the kill: {j:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    a.kill();
    let saved = store.checkpoint(job_id).await.unwrap().expect("a checkpoint survives the server");

    let mut b = Node::spawn_with("b", &db_arg, dir.path(), &every);
    let mut cb = b.client().await;
    // A watcher that joins once b runs the resumed job is handed the profiles
    // taken before the checkpoint (at 0.5–2 s), not only those after it.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let j = get(&mut cb, &id).await;
        if state(&j) == JobState::Running && j.server_id == "b" {
            break;
        }
        assert!(!is_final(state(&j)) && Instant::now() < deadline, "job {id} was not caught running on b: {j:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (events, _) = watch_to_end(&mut cb, &id).await;
    let profiles: Vec<(String, f64)> = events
        .iter()
        .filter_map(|e| match e {
            Event::Profile(p) => Some((p.name.clone(), p.t)),
            _ => None,
        })
        .collect();
    let j = wait_final(&mut cb, &id, Duration::from_secs(90)).await;
    assert_eq!(state(&j), JobState::Succeeded, "{}", j.error);
    assert_eq!((j.attempts, j.server_id.as_str()), (2, "b"));
    let resumed = cb.get_result(pb::GetResultRequest { id: id.clone() }).await.unwrap().into_inner().report_json;
    let report: serde_json::Value = serde_json::from_str(&resumed).unwrap();
    let sections: Vec<(String, f64)> = report["sections"]
        .as_array()
        .expect("the report has its sections")
        .iter()
        .map(|s| (s["name"].as_str().unwrap().to_string(), s["t"].as_f64().unwrap()))
        .collect();
    assert!(sections.len() >= 8, "sections at 0.5–2 s: {sections:?}");
    assert_eq!(profiles, sections, "the watcher on b got every profile of the run once");
    let (step, time) = (report["resumed_from"]["step"].as_u64(), report["resumed_from"]["time"].as_f64());
    let (step, time) = (step.expect("resumed, not restarted"), time.unwrap());
    assert!(time >= 0.4 * 4.0 && step > 0, "resumed from the late checkpoint: step {step}, t = {time}");
    assert_eq!(store.checkpoint(job_id).await.unwrap(), None, "the checkpoint goes with the job's end");

    let reference = cb.submit_case(submit(case())).await.unwrap().into_inner().id;
    let r = wait_final(&mut cb, &reference, Duration::from_secs(90)).await;
    assert_eq!(state(&r), JobState::Succeeded, "{}", r.error);
    let plain = cb.get_result(pb::GetResultRequest { id: reference }).await.unwrap().into_inner().report_json;
    assert!(serde_json::from_str::<serde_json::Value>(&plain).unwrap().get("resumed_from").is_none());
    assert_eq!(comparable(&resumed), comparable(&plain), "the resumed job ends as an uninterrupted one");
    eprintln!(
        "resumed on b from step {step} (t = {time:.3} s of 4 s), checkpoint {} bytes: report bit-identical",
        saved.len()
    );
    store.close().await;
}
