//! End-to-end checks of the gRPC job service: a real server on a loopback
//! port with a temporary SQLite file, driven through the generated tonic
//! client. The restart test runs the real `mpflow serve` binary and kills it.
//!
//! Cases are kept short (coarse meshes, short end times) so the whole file
//! runs in well under two minutes on two busy cores.

use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};

use mpflow::server::proto::simulations_client::SimulationsClient;
use mpflow::server::proto::{self as pb, job_event::Event, JobState};
use mpflow::server::store::Database;
use mpflow::server::{serve, Config};
use tokio::sync::oneshot;
use tonic::transport::Channel;
use tonic::Code;

type Client = SimulationsClient<Channel>;

/// A server running in this process on an ephemeral port.
struct TestServer {
    addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<()>,
    _dir: tempfile::TempDir,
}

impl TestServer {
    async fn start(tweak: impl FnOnce(&mut Config)) -> TestServer {
        let dir = tempfile::tempdir().unwrap();
        let mut config = Config::new(dir.path().join("data"));
        config.db = Database::Sqlite(dir.path().join("jobs.db"));
        config.threads = Some(1);
        config.poll_interval = Duration::from_millis(100);
        config.progress_interval = Duration::from_millis(50);
        tweak(&mut config);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            serve(config, listener, async {
                let _ = stopped.await;
            })
            .await
            .expect("server runs");
        });
        TestServer { addr, stop: Some(stop), task, _dir: dir }
    }

    async fn client(&self) -> Client {
        connect(self.addr).await
    }

    async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        tokio::time::timeout(Duration::from_secs(10), &mut self.task).await.expect("server stops").unwrap();
    }
}

async fn connect(addr: SocketAddr) -> Client {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match SimulationsClient::connect(format!("http://{addr}")).await {
            Ok(c) => return c,
            Err(e) if Instant::now() > deadline => panic!("cannot connect to {addr}: {e}"),
            Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
        }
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

/// The quick job: a hydrostatic column on a coarse mesh for 20 ms.
fn quick() -> pb::CaseSpec {
    preset("hydrostatic-column", &["mesh.cell=0.02", "time.end=0.02"])
}

/// A job with section profiles at t = 0.5 and 1.0 s; runs for about a second,
/// long enough for a watcher attached right after submission to see it run.
fn overfall_short() -> pb::CaseSpec {
    preset("free-overfall", &["mesh.cell=0.03", "time.end=1.5"])
}

/// A job that runs for a minute or more unless stopped.
fn long() -> pb::CaseSpec {
    preset("free-overfall", &[])
}

async fn watch_all(c: &mut Client, id: &str) -> Vec<Event> {
    let mut stream = c.watch_job(pb::WatchJobRequest { id: id.into() }).await.unwrap().into_inner();
    let mut events = Vec::new();
    let collect = async {
        while let Some(ev) = stream.message().await.unwrap() {
            assert_eq!(ev.job_id, id);
            events.push(ev.event.expect("every event has a payload"));
        }
    };
    tokio::time::timeout(Duration::from_secs(60), collect).await.expect("the job finishes");
    events
}

/// Watches until the job reports progress (it is running).
async fn wait_running(c: &mut Client, id: &str) {
    let mut stream = c.watch_job(pb::WatchJobRequest { id: id.into() }).await.unwrap().into_inner();
    let wait = async {
        while let Some(ev) = stream.message().await.unwrap() {
            if let Some(Event::Progress(_)) = ev.event {
                return;
            }
        }
        panic!("stream ended before any progress");
    };
    tokio::time::timeout(Duration::from_secs(30), wait).await.expect("the job starts");
}

async fn wait_final(c: &mut Client, id: &str, within: Duration) -> pb::Job {
    let deadline = Instant::now() + within;
    loop {
        let j = c.get_job(pb::GetJobRequest { id: id.into() }).await.unwrap().into_inner();
        let s = JobState::try_from(j.state).unwrap();
        if matches!(s, JobState::Succeeded | JobState::Failed | JobState::Cancelled) {
            return j;
        }
        assert!(Instant::now() < deadline, "job {id} still {s:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn state(j: &pb::Job) -> JobState {
    JobState::try_from(j.state).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn submit_watch_and_fetch_the_result() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.client().await;

    // A dry run creates no job.
    let plan = c.validate_case(pb::ValidateCaseRequest { case: Some(overfall_short()) }).await.unwrap().into_inner();
    assert_eq!(plan.case_name, "free-overfall");
    assert!(plan.steps > 100 && plan.peak_particles >= plan.initial_particles && plan.memory_bytes > 0);
    assert!(plan.estimated_seconds > 0.0 && plan.scene_toml.contains("cell = 0.03"));
    let none = c.list_jobs(pb::ListJobsRequest::default()).await.unwrap().into_inner();
    assert!(none.jobs.is_empty());

    let job = c.submit_case(submit(overfall_short())).await.unwrap().into_inner();
    assert_eq!(job.case_name, "free-overfall");
    let events = watch_all(&mut c, &job.id).await;
    assert!(matches!(events.first(), Some(Event::Job(_))), "the current state comes first");
    let progress = events.iter().filter(|e| matches!(e, Event::Progress(_))).count();
    let profiles: Vec<_> = events
        .iter()
        .filter_map(|e| match e {
            Event::Profile(p) => Some(p),
            _ => None,
        })
        .collect();
    assert!(progress >= 1, "progress events: {progress}");
    assert!(!profiles.is_empty(), "at least one section profile");
    assert!(profiles.iter().any(|p| p.name == "A-A" && (p.t - 0.5).abs() < 1e-9 && p.depth > 0.0));
    match events.last() {
        Some(Event::Finished(j)) => assert_eq!(state(j), JobState::Succeeded, "{}", j.error),
        other => panic!("last event {other:?}"),
    }

    let r = c.get_result(pb::GetResultRequest { id: job.id.clone() }).await.unwrap().into_inner();
    assert_eq!(r.case_name, "free-overfall");
    let brink = r.metrics.iter().find(|m| m.name == "brink_depth").expect("brink depth metric");
    assert!(brink.reference.is_some() && brink.relative_error.is_some());
    assert!(!r.sections.is_empty() && r.steps > 0 && r.particle_steps_per_second > 0.0);
    assert!(r.mass.unwrap().balance_error < 1e-9);
    let report: serde_json::Value = serde_json::from_str(&r.report_json).unwrap();
    assert_eq!(report["case"], "free-overfall");
    // Wall time on a shared machine is not asserted; the planned particle-steps
    // are (solver/tests/plan.rs).
    println!("estimated {:.2} s, ran {:.2} s", plan.estimated_seconds, r.wall_seconds);

    // A late watcher gets the final state at once and the stream ends.
    let late = watch_all(&mut c, &job.id).await;
    assert_eq!(late.len(), 2, "{late:?}");
    assert!(matches!(&late[1], Event::Finished(j) if state(j) == JobState::Succeeded));

    // The same idempotency key returns the same job; a new one makes a new job.
    let keyed = |key: &str| pb::SubmitCaseRequest { case: Some(quick()), idempotency_key: key.into(), priority: 1 };
    let a = c.submit_case(keyed("k-1")).await.unwrap().into_inner();
    let b = c.submit_case(keyed("k-1")).await.unwrap().into_inner();
    let d = c.submit_case(keyed("k-2")).await.unwrap().into_inner();
    assert_eq!(a.id, b.id);
    assert_ne!(a.id, d.id);

    // Unknown jobs, bad pages.
    let e = c.get_job(pb::GetJobRequest { id: "999".into() }).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let e = c.get_result(pb::GetResultRequest { id: "nope".into() }).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let e = c.watch_job(pb::WatchJobRequest { id: "12345".into() }).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let e = c.cancel_job(pb::CancelJobRequest { id: "12345".into() }).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let e = c.list_jobs(pb::ListJobsRequest { page_size: 9999, ..Default::default() }).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);

    // Paging and the state filter.
    wait_final(&mut c, &d.id, Duration::from_secs(30)).await;
    wait_final(&mut c, &a.id, Duration::from_secs(30)).await;
    let p1 = c.list_jobs(pb::ListJobsRequest { page_size: 2, ..Default::default() }).await.unwrap().into_inner();
    assert_eq!(p1.jobs.len(), 2);
    assert!(!p1.next_page_token.is_empty());
    let p2 = c
        .list_jobs(pb::ListJobsRequest { page_size: 2, page_token: p1.next_page_token, ..Default::default() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(p2.jobs.len(), 1);
    assert!(p2.next_page_token.is_empty());
    let ok = c
        .list_jobs(pb::ListJobsRequest { state: JobState::Succeeded as i32, ..Default::default() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ok.jobs.len(), 3);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_running_and_queued_jobs() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.client().await;
    let running = c.submit_case(submit(long())).await.unwrap().into_inner();
    let queued = c.submit_case(submit(quick())).await.unwrap().into_inner();
    wait_running(&mut c, &running.id).await;

    // No result yet.
    let e = c.get_result(pb::GetResultRequest { id: running.id.clone() }).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(e.message().contains("RUNNING"), "{}", e.message());

    // One worker: the quick job waits behind the long one and is cancelled in the queue.
    let q = c.cancel_job(pb::CancelJobRequest { id: queued.id.clone() }).await.unwrap().into_inner();
    assert_eq!(state(&q), JobState::Cancelled);

    let watcher = {
        let mut c2 = server.client().await;
        let id = running.id.clone();
        tokio::spawn(async move { watch_all(&mut c2, &id).await })
    };
    let t0 = Instant::now();
    let j = c.cancel_job(pb::CancelJobRequest { id: running.id.clone() }).await.unwrap().into_inner();
    let j = if state(&j) == JobState::Cancelled {
        j
    } else {
        wait_final(&mut c, &running.id, Duration::from_secs(10)).await
    };
    assert_eq!(state(&j), JobState::Cancelled, "{j:?}");
    assert!(t0.elapsed() < Duration::from_secs(5));
    assert!(j.error.contains("cancelled"), "{}", j.error);
    let events = watcher.await.unwrap();
    assert!(matches!(events.last(), Some(Event::Finished(j)) if state(j) == JobState::Cancelled));

    // Cancelling again is harmless; cancelling a finished job is refused.
    let again = c.cancel_job(pb::CancelJobRequest { id: running.id.clone() }).await.unwrap().into_inner();
    assert_eq!(state(&again), JobState::Cancelled);
    let done = c.submit_case(submit(quick())).await.unwrap().into_inner();
    let done = wait_final(&mut c, &done.id, Duration::from_secs(30)).await;
    assert_eq!(state(&done), JobState::Succeeded, "{}", done.error);
    let e = c.cancel_job(pb::CancelJobRequest { id: done.id.clone() }).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    // The cancelled run keeps what it measured; the job cancelled in the queue has nothing.
    let partial = c.get_result(pb::GetResultRequest { id: running.id.clone() }).await.unwrap().into_inner();
    let failure = partial.failure.clone().expect("a cancelled run says so");
    assert_eq!(failure.kind, "cancelled");
    assert!(partial.steps > 0 && failure.step == partial.steps, "{partial:?}");
    assert!(partial.report_json.contains("\"failure\""));
    let e = c.get_result(pb::GetResultRequest { id: queued.id.clone() }).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unstable_run_fails_with_the_solvers_message() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.client().await;
    // Released from zero stress at Courant 2: the solver stops it within steps.
    let case =
        preset("hydrostatic-column", &["mesh.cell=0.01", "time.end=0.05", "time.courant=2", "water.0.stress=zero"]);
    let job = c.submit_case(submit(case)).await.unwrap().into_inner();
    let events = watch_all(&mut c, &job.id).await;
    let last = match events.last() {
        Some(Event::Finished(j)) => j.clone(),
        other => panic!("{other:?}"),
    };
    assert_eq!(state(&last), JobState::Failed);
    assert!(last.error.contains("unstable at step"), "{}", last.error);
    // Its result is what it measured up to the failure, and says where it stopped.
    let r = c.get_result(pb::GetResultRequest { id: job.id.clone() }).await.unwrap().into_inner();
    let failure = r.failure.clone().expect("a failed run says so");
    assert_eq!(failure.kind, "unstable");
    assert!(failure.error.contains("unstable at step"), "{}", failure.error);
    assert!(r.steps > 0 && r.end_time < 0.05 && (failure.time - r.end_time).abs() < 1e-12, "{r:?}");
    assert!(r.mass.is_some_and(|m| m.initial > 0.0));
    server.stop().await;
}

fn toml_case(text: &str) -> pb::CaseSpec {
    pb::CaseSpec { source: Some(pb::case_spec::Source::SceneToml(text.into())), overrides: vec![] }
}

fn structured(cell: f64, end: Option<f64>) -> pb::CaseSpec {
    let scene = pb::Scene {
        name: "structured".into(),
        mesh: Some(pb::MeshSpec {
            cell,
            boxes: vec![pb::BoxSpec { min: vec![0.0, 0.0], max: vec![0.2, 0.2] }],
            thickness: None,
        }),
        time: end.map(|end| pb::TimeSpec { end, ..Default::default() }),
        water: vec![pb::WaterSpec { min: vec![0.0, 0.0], max: vec![0.2, 0.1], ..Default::default() }],
        ..Default::default()
    };
    pb::CaseSpec { source: Some(pb::case_spec::Source::Scene(scene)), overrides: vec![] }
}

fn weir(overrides: &[&str]) -> pb::CaseSpec {
    preset("broad-crested-weir", overrides)
}

/// The structured scene with a solid of these vertices.
fn structured_solid(polygon: Vec<Vec<f64>>) -> pb::CaseSpec {
    let mut case = structured(0.02, Some(0.01));
    if let Some(pb::case_spec::Source::Scene(s)) = &mut case.source {
        s.solids = vec![pb::SolidSpec {
            polygon: polygon.into_iter().map(|xy| pb::Vertex { xy }).collect(),
            ..Default::default()
        }];
    }
    case
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_scenes_are_invalid_arguments() {
    let server = TestServer::start(|c| c.limits.max_sim_time = 10.0).await;
    let mut c = server.client().await;
    let column = |o: &[&str]| preset("hydrostatic-column", o);
    let overfall = |o: &[&str]| preset("free-overfall", o);
    // (case, text the message must contain)
    let cases: Vec<(Option<pb::CaseSpec>, &str)> = vec![
        (None, "case"),
        (Some(pb::CaseSpec::default()), "case"),
        (Some(preset("no-such-case", &[])), "case.preset"),
        (Some(column(&["mesh.cell=0"])), "mesh.cell"),
        (Some(column(&["mesh.cell=-0.01"])), "mesh.cell"),
        (Some(column(&["mesh.cell=nan"])), "mesh.cell"),
        (Some(column(&["mesh.cell=1e-4"])), "mesh.cell"),
        (Some(overfall(&["mesh.cell=0.0005"])), "mesh.cell"),
        (Some(column(&["particles.per_element=0"])), "particles.per_element"),
        (Some(column(&["particles.per_element=100000"])), "particles.per_element"),
        (Some(column(&["time.end=0"])), "time.end"),
        (Some(column(&["time.end=-1"])), "time.end"),
        (Some(column(&["time.end=inf"])), "time.end"),
        (Some(column(&["time.end=3600"])), "time.end"),
        (Some(column(&["time.courant=50"])), "time.courant"),
        (Some(column(&["material.density=0"])), "material.density"),
        (Some(column(&["material.bulk_modulus=-5"])), "material.bulk_modulus"),
        (Some(column(&["gravity=[0.0, nan]"])), "gravity"),
        (Some(column(&["dimension=4"])), "dimension"),
        (Some(column(&["mesh.size=3"])), "mesh.size"),
        (Some(column(&["no_such_key=1"])), "no_such_key"),
        (Some(column(&["mesh.cell"])), "KEY=VALUE"),
        (Some(column(&["water.0.max=[-1.0, -1.0]"])), "water"),
        (Some(overfall(&["inflow.0.min=[0.3, 0.0]", "inflow.0.max=[0.3, 0.15]"])), "inflow"),
        (Some(overfall(&["inflow.0.face=sideways"])), "sideways"),
        (Some(overfall(&["sections.0.x=5.0"])), "sections[0].x"),
        (Some(overfall(&["metrics.0.name=beauty"])), "metrics[0].name"),
        (Some(column(&["output.series=[\"nope\"]"])), "output.series"),
        (Some(toml_case("this is not TOML at all")), "scene"),
        (Some(toml_case("name = \"x\"\n[time]\nend = 0.1\n")), "mesh"),
        (Some(toml_case("[mesh]\ncell = 0.02\nboxes = []\n[time]\nend = 0.1\n")), "mesh.boxes"),
        (Some(structured(0.0, Some(0.01))), "mesh.cell"),
        (Some(structured(0.02, None)), "time"),
        (Some(structured(f64::NAN, Some(0.01))), "mesh.cell"),
        // The absorbing outflow (issue 11).
        (Some(overfall(&["outflow.0.pressure=hydrostatic_absorbing"])), "outflow[0].level"),
        (Some(overfall(&["outflow.0.absorb_time=0"])), "outflow[0].absorb_time"),
        (Some(overfall(&["outflow.0.mean_velocity=nan"])), "outflow[0].mean_velocity"),
        (Some(overfall(&["outflow.0.mean_velocity=1e9"])), "outflow[0].mean_velocity"),
        (Some(overfall(&["outflow.0.pressure=absorbent"])), "absorbent"),
        // Solids and friction (issue 12).
        (Some(weir(&["solids.0.polygon=[[0.8, 0.0], [1.3, 0.0]]"])), "solids[0].polygon"),
        (Some(weir(&["solids.0.polygon=[]"])), "solids[0].polygon"),
        (Some(weir(&["solids.0.polygon=[[0.0, 0.0], [1.0, 0.3], [1.0, 0.0], [0.0, 0.3]]"])), "solids[0].polygon"),
        (Some(weir(&["solids.0.polygon=[[0.8, 0.0], [1.3, 0.0], [1.3, 0.0], [0.8, 0.1]]"])), "solids[0].polygon"),
        (Some(weir(&["solids.0.polygon=[[0.8, 0.0], [1.3, 0.0], [nan, 0.1]]"])), "solids[0].polygon[2][0]"),
        (Some(weir(&["solids.0.polygon=[[0.8, 0.0], [1.3, 0.0], [inf, 0.1]]"])), "solids[0].polygon[2][0]"),
        (Some(weir(&["solids.0.polygon=[[0.8, 0.0, 0.0], [1.3, 0.0], [1.3, 0.1]]"])), "solids[0].polygon[0]"),
        (Some(weir(&["solids.0.polygon=[[5.0, 5.0], [6.0, 5.0], [6.0, 6.0]]"])), "solids[0].polygon"),
        (Some(weir(&["solids.0.polygon=[[0.0, -5.0], [1.0, -5.0], [1.0, -4.0]]"])), "solids[0].polygon"),
        (Some(weir(&["solids.0.polygon=[[0.8, 0.0], [1.3, 0.0], [1.05, 1e9]]"])), "solids[0].polygon[2][1]"),
        (Some(weir(&["solids.0.polygon=\"triangle\""])), "solids[0].polygon"),
        (Some(weir(&["solids.0.stl=\"weir.stl\""])), "solids[0]"),
        (Some(weir(&["dimension=3", "solids.0.polygon=[]", "solids.0.stl=\"weir.stl\""])), "solids[0].stl"),
        (Some(weir(&["solids.0.extrude={ axis = \"y\", from = 0.0, to = 0.3 }"])), "solids[0].extrude"),
        (
            Some(weir(&["dimension=3", "solids.0.extrude={ axis = \"y\", from = 0.3, to = 0.1 }"])),
            "solids[0].extrude.to",
        ),
        (
            Some(weir(&["dimension=3", "solids.0.extrude={ axis = \"w\", from = 0.0, to = 0.1 }"])),
            "solids[0].extrude.axis",
        ),
        (Some(weir(&["solids.0.wall=\"sticky\""])), "solids[0].wall"),
        (Some(weir(&["solids.0.shape=\"round\""])), "shape"),
        (Some(weir(&["solids.0.friction={ manning = -0.01 }"])), "solids[0].friction.manning"),
        (Some(weir(&["solids.0.friction={ manning = 0.01, roughness = 0.001 }"])), "solids[0].friction"),
        (Some(weir(&["solids.0.friction={}"])), "solids[0].friction"),
        (Some(weir(&["boundary.friction={ manning = nan }"])), "boundary.friction.manning"),
        (Some(weir(&["boundary.friction={ roughness = 0.0 }"])), "boundary.friction.roughness"),
        (Some(weir(&["boundary.friction={ manning = 5.0 }"])), "boundary.friction.manning"),
        (Some(weir(&["boundary.solid_reach=-1"])), "boundary.solid_reach"),
        (Some(weir(&["particles.shifting=1.5"])), "particles.shifting"),
        (Some(weir(&["boundary.solid_method=\"voxels\""])), "boundary.solid_method"),
        (Some(weir(&["inflow.0.discharge=-0.05"])), "inflow[0].discharge"),
        (Some(weir(&["inflow.0.velocity=1.0"])), "inflow[0].discharge"),
        (Some(weir(&["inflow.0.min_depth=2.0"])), "inflow[0].min_depth"),
        (Some(weir(&["metrics.0.level=nan"])), "metrics[0].level"),
        (Some(structured_solid(vec![vec![0.1, 0.0], vec![0.2, 0.0]])), "solids[0].polygon"),
        (
            Some(structured_solid(vec![vec![0.0, 0.0], vec![0.2, 0.2], vec![0.2, 0.0], vec![0.0, 0.2]])),
            "solids[0].polygon",
        ),
    ];
    assert!(cases.len() >= 20);
    for (i, (case, needle)) in cases.into_iter().enumerate() {
        let e = c.submit_case(pb::SubmitCaseRequest { case: case.clone(), ..Default::default() }).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "case {i}: {e:?}");
        assert!(e.message().contains(needle), "case {i}: {:?} should name {needle:?}", e.message());
        let e = c.validate_case(pb::ValidateCaseRequest { case }).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "validate case {i}");
        // Still serving.
        c.list_jobs(pb::ListJobsRequest::default()).await.unwrap_or_else(|e| panic!("after case {i}: {e}"));
    }
    let none = c.list_jobs(pb::ListJobsRequest::default()).await.unwrap().into_inner();
    assert!(none.jobs.is_empty(), "no job was created by a bad scene");
    // And a good structured scene runs.
    let ok = c.submit_case(submit(structured(0.02, Some(0.01)))).await.unwrap().into_inner();
    let done = wait_final(&mut c, &ok.id, Duration::from_secs(30)).await;
    assert_eq!(state(&done), JobState::Succeeded, "{}", done.error);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fifty_jobs_all_finish_and_the_queue_limit_holds() {
    let server = TestServer::start(|c| {
        c.workers = 2;
        c.queue_limit = 60;
    })
    .await;
    let c = server.client().await;
    let t0 = Instant::now();
    let mut submits = Vec::new();
    for i in 0..50 {
        let mut c = c.clone();
        submits.push(tokio::spawn(async move {
            let req = pb::SubmitCaseRequest { case: Some(quick()), priority: i % 3, ..Default::default() };
            c.submit_case(req).await.unwrap().into_inner().id
        }));
    }
    let mut ids = Vec::new();
    for s in submits {
        ids.push(s.await.unwrap());
    }
    let mut unique = ids.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), 50);
    let mut c = c.clone();
    for id in &ids {
        let j = wait_final(&mut c, id, Duration::from_secs(90)).await;
        assert_eq!(state(&j), JobState::Succeeded, "job {id}: {}", j.error);
        assert_eq!(j.attempts, 1);
    }
    let elapsed = t0.elapsed();
    let all = c
        .list_jobs(pb::ListJobsRequest { state: JobState::Succeeded as i32, page_size: 500, ..Default::default() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(all.jobs.len(), 50, "no job lost");
    for id in ids.iter().take(5) {
        c.get_result(pb::GetResultRequest { id: id.clone() }).await.unwrap();
    }
    eprintln!("50 jobs submitted and finished in {:.2} s", elapsed.as_secs_f64());

    // The queue limit: fill the queue behind a long job, then one more is refused.
    let long_job = c.submit_case(submit(long())).await.unwrap().into_inner();
    let long_job2 = c.submit_case(submit(long())).await.unwrap().into_inner();
    wait_running(&mut c, &long_job.id).await;
    wait_running(&mut c, &long_job2.id).await;
    let mut queued = Vec::new();
    for _ in 0..60 {
        queued.push(c.submit_case(submit(quick())).await.unwrap().into_inner().id);
    }
    let e = match c.submit_case(submit(quick())).await {
        Err(e) => e,
        Ok(accepted) => {
            let mut states = Vec::new();
            for id in [&long_job.id, &long_job2.id] {
                let j = c.get_job(pb::GetJobRequest { id: id.clone() }).await.unwrap().into_inner();
                states.push(format!("{id}: {:?} {}", state(&j), j.error));
            }
            panic!("job {} accepted past the queue limit; long jobs: {states:?}", accepted.into_inner().id);
        }
    };
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    for id in queued.iter().chain([&long_job.id, &long_job2.id]) {
        c.cancel_job(pb::CancelJobRequest { id: id.clone() }).await.unwrap();
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn token_is_required_when_configured() {
    let server = TestServer::start(|c| c.token = Some("s3cret".into())).await;
    let mut c = server.client().await;
    let e = c.list_jobs(pb::ListJobsRequest::default()).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    let mut req = tonic::Request::new(pb::ListJobsRequest::default());
    req.metadata_mut().insert("authorization", "Bearer wrong".parse().unwrap());
    assert_eq!(c.list_jobs(req).await.unwrap_err().code(), Code::Unauthenticated);
    let mut req = tonic::Request::new(pb::ListJobsRequest::default());
    req.metadata_mut().insert("authorization", "Bearer s3cret".parse().unwrap());
    c.list_jobs(req).await.unwrap();
    // The scheme is case-insensitive (RFC 7235).
    let mut req = tonic::Request::new(pb::ListJobsRequest::default());
    req.metadata_mut().insert("authorization", "bearer s3cret".parse().unwrap());
    c.list_jobs(req).await.unwrap();
    server.stop().await;
}

/// The real binary, as a child process.
struct Child {
    child: std::process::Child,
    addr: SocketAddr,
}

fn free_port() -> SocketAddr {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap()
}

fn spawn_server(data: &Path) -> Child {
    let addr = free_port();
    let log = std::fs::OpenOptions::new().create(true).append(true).open(data.join("server.log")).unwrap();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_mpflow"))
        .args(["serve", "--listen", &addr.to_string(), "--threads", "1", "--lease-seconds", "2"])
        .arg("--data-dir")
        .arg(data)
        .env("MPFLOW_LOG", "info")
        .stdout(std::process::Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    Child { child, addr }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_survives_sigkill_and_sigterm_of_the_server() {
    let dir = tempfile::tempdir().unwrap();
    // Runs about two seconds on one thread.
    let case = preset("free-overfall", &["mesh.cell=0.03", "particles.per_element=4", "time.end=2.0"]);

    let mut first = spawn_server(dir.path());
    let mut c = connect(first.addr).await;
    let job = c.submit_case(submit(case)).await.unwrap().into_inner();
    wait_running(&mut c, &job.id).await;
    first.child.kill().unwrap(); // SIGKILL: no chance to clean up
    first.child.wait().unwrap();

    let mut second = spawn_server(dir.path());
    let mut c = connect(second.addr).await;
    let events = watch_all(&mut c, &job.id).await;
    let last = match events.last() {
        Some(Event::Finished(j)) => j.clone(),
        other => panic!("{other:?}"),
    };
    assert_eq!(state(&last), JobState::Succeeded, "{}", last.error);
    assert_eq!(last.attempts, 2, "the crashed attempt counts");
    let r = c.get_result(pb::GetResultRequest { id: job.id.clone() }).await.unwrap().into_inner();
    assert!((r.end_time - 2.0).abs() < 1e-6);

    // SIGTERM: the running job is stopped, re-queued without using an attempt,
    // and the process exits within a few seconds.
    let long_job = c.submit_case(submit(long())).await.unwrap().into_inner();
    wait_running(&mut c, &long_job.id).await;
    let t0 = Instant::now();
    let status = std::process::Command::new("kill").args(["-TERM", &second.child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let code = second.child.wait().unwrap();
    let took = t0.elapsed();
    assert!(took < Duration::from_secs(5), "shutdown took {took:?}");
    assert!(code.success(), "exit status {code:?}");
    let log = std::fs::read_to_string(dir.path().join("server.log")).unwrap();
    assert!(log.contains("stopped by shutdown; back in the queue"), "{log}");

    let mut third = spawn_server(dir.path());
    let mut c = connect(third.addr).await;
    let j = c.get_job(pb::GetJobRequest { id: long_job.id.clone() }).await.unwrap().into_inner();
    assert!(matches!(state(&j), JobState::Queued | JobState::Running), "{j:?}");
    assert!(j.attempts <= 1, "a graceful stop does not count: {}", j.attempts);
    c.cancel_job(pb::CancelJobRequest { id: long_job.id.clone() }).await.unwrap();
    third.child.kill().unwrap();
    third.child.wait().unwrap();
    eprintln!("SIGTERM to exit: {:.2} s", took.as_secs_f64());
}

/// A memory figure of a process from `/proc/PID/status`, in KiB
/// (`VmHWM`: the peak resident set; `VmRSS`: the resident set now).
fn memory_kib(pid: u32, key: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = status.lines().find(|l| l.starts_with(key)).unwrap_or_else(|| panic!("no {key} in {status}"));
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

/// Hole 1 of issue 13: a dry run (ValidateCase) of a case far too fine to
/// run is planned from counts and checked against the limits before its
/// points or its mesh are built, so the server's peak memory barely moves
/// (the plan counts cells, a few bytes each under the 4e6-cell cap:
/// measured 16 → 35 MiB). Before the fix `free-overfall` at
/// `mesh.cell=3e-4` took the server from 11 MiB to 994 MiB. The real
/// binary, so the peak is the server's alone.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dry_run_of_a_huge_case_does_not_build_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = spawn_server(dir.path());
    let mut c = connect(server.addr).await;
    let pid = server.child.id();
    // A first small dry run: the peak after it is the server's working size.
    c.validate_case(pb::ValidateCaseRequest { case: Some(quick()) }).await.unwrap();
    let before = memory_kib(pid, "VmHWM");
    for cell in ["3e-4", "1e-4", "1e-5"] {
        for dimension in ["2", "3"] {
            let case = preset("free-overfall", &[&format!("mesh.cell={cell}"), &format!("dimension={dimension}")]);
            let t = Instant::now();
            let answer = c.validate_case(pb::ValidateCaseRequest { case: Some(case) }).await;
            let took = t.elapsed();
            match answer {
                Ok(plan) => eprintln!("cell {cell}, {dimension}D: planned in {took:?}: {:?}", plan.into_inner()),
                Err(e) => {
                    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
                    // Hole 6: 1e-5 was refused with "expected 1e-5 ≤ cell ≤ 100".
                    assert!(!e.message().contains("1e-5 ≤ cell"), "a value in the stated range: {}", e.message());
                    eprintln!("cell {cell}, {dimension}D: refused in {took:?}: {}", e.message());
                }
            }
            assert!(took < Duration::from_secs(5), "a dry run from counts is quick: {took:?}");
        }
    }
    let after = memory_kib(pid, "VmHWM");
    eprintln!("server peak resident set: {} KiB before, {} KiB after the huge dry runs", before, after);
    assert!(after < before + 64 * 1024, "the dry runs raised the peak from {before} to {after} KiB");
    server.child.kill().unwrap();
    server.child.wait().unwrap();
}

/// Bytes of a status as a client receives it: the message and every metadata entry.
fn status_bytes(e: &tonic::Status) -> (usize, usize) {
    let meta: usize = e
        .metadata()
        .iter()
        .map(|kv| match kv {
            tonic::metadata::KeyAndValueRef::Ascii(k, v) => k.as_str().len() + v.as_bytes().len(),
            tonic::metadata::KeyAndValueRef::Binary(k, v) => k.as_str().len() + v.as_encoded_bytes().len(),
        })
        .sum();
    (e.message().len(), meta)
}

fn field(e: &tonic::Status) -> String {
    e.metadata().get("mpflow-field").map(|v| v.to_str().unwrap().to_string()).unwrap_or_default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversize_and_echoing_requests_get_short_invalid_arguments() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.client().await;
    let column = |o: Vec<String>| pb::CaseSpec {
        source: Some(pb::case_spec::Source::Preset("hydrostatic-column".into())),
        overrides: o,
    };
    let deep = format!("name = \"deep\"\nx = {}{}\n", "[".repeat(20_000), "]".repeat(20_000));
    let column_toml = include_str!("../cases/hydrostatic-column.toml");
    let long_name =
        column_toml.replacen("name = \"hydrostatic-column\"", &format!("name = \"{}\"", "n".repeat(200)), 1);
    assert_ne!(long_name, column_toml);
    // (case, the field the error must name)
    let cases: Vec<(pb::CaseSpec, &str)> = vec![
        // A 20 kB override key: over the per-override limit.
        (column(vec![format!("{}=1", "k".repeat(20_000))]), "case.overrides[0]"),
        // An unknown key just under that limit: the solver's message echoes it, capped.
        (column(vec![format!("{}=1", "k".repeat(250))]), "kkkk"),
        // A value 20 000 arrays deep: the TOML parser's message quotes the line, capped.
        (toml_case(&deep), "scene"),
        (toml_case(&long_name), "name"),
        (column(vec![format!("name={}", "n".repeat(200))]), "name"),
        (column(vec!["a=1".to_string(); 65]), "case.overrides"),
        (toml_case(&"#".repeat(300_000)), "case.scene_toml"),
        (preset(&"p".repeat(5000), &[]), "case.preset"),
    ];
    for (i, (case, needle)) in cases.into_iter().enumerate() {
        for e in [
            c.submit_case(submit(case.clone())).await.unwrap_err(),
            c.validate_case(pb::ValidateCaseRequest { case: Some(case) }).await.unwrap_err(),
        ] {
            assert_eq!(e.code(), Code::InvalidArgument, "case {i}: {e:?}");
            let (message, metadata) = status_bytes(&e);
            assert!(message < 1024 && metadata < 1024, "case {i}: message {message} B, metadata {metadata} B");
            assert!(e.message().contains(needle) || field(&e).contains(needle), "case {i}: {e:?}");
        }
    }
    // Keys: a 3 MB one (the issue's), one just over the limit, and one at it.
    for key in ["k".repeat(3 << 20), "k".repeat(129)] {
        let req = pb::SubmitCaseRequest { case: Some(quick()), idempotency_key: key, ..Default::default() };
        let e = c.submit_case(req).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert_eq!(field(&e), "idempotency_key");
        assert!(e.message().contains("128 bytes") && e.message().len() < 200, "{}", e.message());
    }
    let req = pb::SubmitCaseRequest { case: Some(quick()), idempotency_key: "k".repeat(128), ..Default::default() };
    c.submit_case(req).await.unwrap();
    // Page tokens: only a job id from next_page_token.
    for token in ["garbage", "-1", "0", "+5", " 5", "1e3", &"9".repeat(5000)] {
        let e =
            c.list_jobs(pb::ListJobsRequest { page_token: token.to_string(), ..Default::default() }).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{token:?}");
        assert_eq!(field(&e), "page_token", "{token:?}");
        assert!(e.message().len() < 300, "{token:?}");
    }
    // Job ids past any i64 are refused by size, without echoing them.
    let e = c.get_job(pb::GetJobRequest { id: "9".repeat(100_000) }).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().len() < 200 && field(&e) == "id", "{}", e.message());
    // Still serving, and only the one good job exists.
    let all = c.list_jobs(pb::ListJobsRequest::default()).await.unwrap().into_inner();
    assert_eq!(all.jobs.len(), 1);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idempotency_key_reused_for_another_case_is_already_exists() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.client().await;
    let keyed = |case: pb::CaseSpec, priority: i32| pb::SubmitCaseRequest {
        case: Some(case),
        idempotency_key: "run-7".into(),
        priority,
    };
    let a = c.submit_case(keyed(quick(), 0)).await.unwrap().into_inner();
    // The same case, however it is written, is the same job.
    let same = c.submit_case(keyed(quick(), 0)).await.unwrap().into_inner();
    assert_eq!(same.id, a.id);
    let other = preset("hydrostatic-column", &["mesh.cell=0.02", "time.end=0.03"]);
    for req in [keyed(other, 0), keyed(quick(), 5)] {
        let e = c.submit_case(req).await.unwrap_err();
        assert_eq!(e.code(), Code::AlreadyExists, "{e:?}");
        assert_eq!(field(&e), "idempotency_key");
        assert!(e.message().contains("idempotency_key") && e.message().contains(&format!("job {}", a.id)));
    }
    let jobs = c.list_jobs(pb::ListJobsRequest::default()).await.unwrap().into_inner().jobs;
    assert_eq!(jobs.len(), 1);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dry_runs_wait_for_a_planning_slot_or_are_refused() {
    let server = TestServer::start(|c| {
        c.planners = 1;
        c.planning_wait = Duration::from_millis(1);
    })
    .await;
    let mut c = server.client().await;
    // One plan first, so the burst below does not wait for the server's start.
    c.validate_case(pb::ValidateCaseRequest { case: Some(quick()) }).await.unwrap();
    // A case whose plan takes a while (a fine 3D mesh 0.1 m thick), sent
    // eight times at once.
    let heavy = preset("dam-break", &["dimension=3", "mesh.cell=0.006", "mesh.thickness=0.1"]);
    let mut calls = Vec::new();
    for _ in 0..8 {
        let mut c = c.clone();
        let case = heavy.clone();
        calls.push(tokio::spawn(async move {
            let t = Instant::now();
            (c.validate_case(pb::ValidateCaseRequest { case: Some(case) }).await, t.elapsed())
        }));
    }
    let (mut ok, mut refused) = (0, 0);
    for call in calls {
        match call.await.unwrap() {
            (Ok(_), t) => {
                ok += 1;
                eprintln!("planned in {:.0} ms", t.as_secs_f64() * 1e3);
            }
            (Err(e), _) => {
                assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
                assert!(e.message().contains("planning"), "{}", e.message());
                refused += 1;
            }
        }
    }
    assert!(ok >= 1 && refused >= 1, "{ok} planned, {refused} refused");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_with_a_self_signed_certificate_and_a_lowercase_bearer() {
    use tonic::transport::{Certificate, ClientTlsConfig, Endpoint};
    let dir = tempfile::tempdir().unwrap();
    let made = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let cert_pem = made.cert.pem();
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, &cert_pem).unwrap();
    std::fs::write(&key, made.signing_key.serialize_pem()).unwrap();
    let server = TestServer::start(|c| {
        c.tls = Some(mpflow::server::config::TlsFiles { cert: cert.clone(), key: key.clone() });
        c.token = Some("s3cret".into());
    })
    .await;
    let tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(&cert_pem)).domain_name("localhost");
    let channel = Endpoint::from_shared(format!("https://{}", server.addr))
        .unwrap()
        .tls_config(tls)
        .unwrap()
        .connect()
        .await
        .expect("a TLS connection that trusts the certificate");
    let mut c = SimulationsClient::new(channel);
    for scheme in ["Bearer", "bearer", "BEARER"] {
        let mut req = tonic::Request::new(pb::ListJobsRequest::default());
        req.metadata_mut().insert("authorization", format!("{scheme} s3cret").parse().unwrap());
        c.list_jobs(req).await.unwrap_or_else(|e| panic!("{scheme}: {e}"));
    }
    let e = c.list_jobs(pb::ListJobsRequest::default()).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    // `mpflow health --tls-ca` (the container's health check) over TLS.
    let probe = |tls_ca| mpflow::server::health_probe::HealthArgs {
        addr: server.addr.to_string(),
        service: "mpflow.v1.Simulations".into(),
        timeout: 5.0,
        tls_ca,
        tls_domain: "localhost".into(),
    };
    mpflow::server::health_probe::probe(&probe(Some(cert.clone()))).await.expect("SERVING over TLS");
    assert!(mpflow::server::health_probe::probe(&probe(None)).await.is_err());
    // A plaintext client gets no answer from a TLS listener.
    let plain = tokio::time::timeout(Duration::from_secs(5), async {
        let mut p = SimulationsClient::connect(format!("http://{}", server.addr))
            .await
            .map_err(Box::<dyn std::error::Error>::from)?;
        p.list_jobs(pb::ListJobsRequest::default()).await.map(|_| ()).map_err(Box::<dyn std::error::Error>::from)
    })
    .await;
    assert!(!matches!(plain, Ok(Ok(()))), "plaintext must not be served");
    // A client that does not trust the certificate is refused.
    let untrusted = Endpoint::from_shared(format!("https://{}", server.addr))
        .unwrap()
        .tls_config(ClientTlsConfig::new().domain_name("localhost"))
        .unwrap()
        .connect()
        .await;
    if let Ok(ch) = untrusted {
        assert!(SimulationsClient::new(ch).list_jobs(pb::ListJobsRequest::default()).await.is_err());
    }
    server.stop().await;
}
