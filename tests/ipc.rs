//! The simulator and a client as two real processes over real shared memory.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use forage_ipc::client::SendError;
use forage_ipc::{ClientBuilder, ConnectError, RecvError};

use common::process::{binary, connect, run_name, serve_with, wait_for_log, Killed};
use forage_sim::render::{RenderConfig, Renderer};
use forage_sim::wanderer::Wanderer;
use forage_sim::{ArenaBatch, BatchConfig, StepBuffers};

fn serve(run: &str, envs: usize, seed: u64) -> Killed {
    serve_with(run, envs, seed, &[])
}

#[test]
fn frames_over_ipc_equal_the_in_process_renderers() {
    let (n, seed) = (4, 7);
    let run = run_name("frames");
    let _server = serve(&run, n, seed);
    let mut client = connect(&run);
    assert_eq!(client.shape().arenas, n);

    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: n,
        seed,
        ..BatchConfig::default()
    })
    .unwrap();
    let mut renderer = Renderer::new(RenderConfig::default(), &batch).unwrap();
    let mut frames = vec![0u8; n * renderer.frame_bytes()];
    let mut out = StepBuffers::new(n);
    let mut walker = Wanderer::new(n, 3);

    renderer.render(&batch, &mut frames).unwrap();
    batch.observe(&mut out.as_outputs()).unwrap();
    {
        let first = client.recv().unwrap();
        assert!(first.frames() == frames, "first observation");
        assert_eq!(
            first.columns(),
            out.columns(),
            "first observation's columns"
        );
    }
    // Even arenas walk to their targets (trials end in success, episodes return), odd ones
    // wander: every column takes non-zero values that the comparison then covers.
    let (mut successes, mut ended) = (0, 0);
    for step in 1..=60 {
        let mut actions = walker.actions().to_vec();
        for (i, a) in actions.iter_mut().enumerate().step_by(2) {
            *a = common::walk_to_target(&batch.arenas()[i]);
        }
        client.send(&actions).unwrap();
        let got = client.recv().unwrap();
        batch.step(&actions, &mut out.as_outputs()).unwrap();
        renderer.render(&batch, &mut frames).unwrap();
        let view = got.view();
        assert_eq!(view.header.step, step);
        assert!(view.frames == frames, "step {step}: frames differ");
        assert!(got.final_frames().is_none(), "not asked for");
        // All eight per-arena columns: rewards, episode return and length, distance,
        // terminated, truncated, success, condition.
        assert_eq!(view.columns, out.columns(), "step {step}: columns differ");
        successes += out.success.iter().filter(|&&s| s != 0).count();
        ended += out.episode_length.iter().filter(|&&l| l != 0).count();
    }
    assert!(
        successes > 0 && ended > 0,
        "the run should end trials: {successes} successes, {ended} episodes"
    );
}

#[test]
fn final_frames_are_the_views_ended_trials_ended_on() {
    let (n, seed) = (4, 9);
    let run = run_name("final");
    let _server = serve_with(&run, n, seed, &["--distance", "1.5"]);
    let mut client = ClientBuilder::new(&run)
        .final_frames(true)
        .timeout(Duration::from_secs(60))
        .connect()
        .expect("connecting to the server");
    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: n,
        seed,
        curriculum: forage_sim::CurriculumMode::Evaluation { distance: 1.5 },
        ..BatchConfig::default()
    })
    .unwrap();
    let mut renderer = Renderer::new(RenderConfig::default(), &batch).unwrap();
    let bytes = renderer.frame_bytes();
    let (mut frames, mut last_views) = (vec![0u8; n * bytes], vec![0u8; n * bytes]);
    let mut out = StepBuffers::new(n);
    drop(client.recv().unwrap());
    let mut compared = 0;
    for step in 1..=80 {
        let actions: Vec<[f32; 3]> = batch.arenas().iter().map(common::walk_to_target).collect();
        client.send(&actions).unwrap();
        let got = client.recv().unwrap();
        // In process: the view each arena has where its trial ended, then the next trials.
        let ended = batch
            .step_holding_ends(&actions, &mut out.as_outputs())
            .unwrap();
        if ended {
            renderer.render(&batch, &mut last_views).unwrap();
        }
        batch.start_held_trials(&mut out.as_outputs());
        renderer.render(&batch, &mut frames).unwrap();
        assert!(got.frames() == frames, "step {step}: frames differ");
        assert_eq!(got.columns(), out.columns(), "step {step}");
        let final_frames = got.final_frames().expect("asked for");
        for i in (0..n).filter(|&i| out.done(i)) {
            let arena = i * bytes..(i + 1) * bytes;
            assert!(
                final_frames[arena.clone()] == last_views[arena.clone()],
                "step {step}, arena {i}: the final frame differs"
            );
            assert!(
                final_frames[arena.clone()] != frames[arena],
                "step {step}, arena {i}: the final frame is the next trial's first"
            );
            compared += 1;
        }
    }
    assert!(
        compared >= 8,
        "trials ended: {compared} final frames compared"
    );
}

#[test]
fn split_mode_serves_two_halves_in_turn_with_the_frames_of_one_batch() {
    let (n, seed) = (4, 11);
    let run = run_name("split");
    let _server = serve_with(&run, n, seed, &["--split", "2"]);
    let mut client = connect(&run);
    assert_eq!((client.parts(), client.shape().arenas), (2, n / 2));

    // The reference: all four arenas in one in-process batch.
    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: n,
        seed,
        conditions: forage_sim::ConditionSchedule::Fixed(forage_sim::Condition::Normal),
        ..BatchConfig::default()
    })
    .unwrap();
    let mut renderer = Renderer::new(RenderConfig::default(), &batch).unwrap();
    let frame = renderer.frame_bytes();
    let mut frames = vec![0u8; n * frame];
    let mut out = StepBuffers::new(n);
    let mut walker = Wanderer::new(n, 5);
    renderer.render(&batch, &mut frames).unwrap();
    batch.observe(&mut out.as_outputs()).unwrap();
    for step in 0..12u64 {
        let actions = walker.actions().to_vec();
        for part in 0..2 {
            let got = client.recv().unwrap();
            assert_eq!((got.part(), got.step()), (part, step));
            let arenas = part * 2..part * 2 + 2;
            assert!(
                got.frames() == &frames[arenas.start * frame..arenas.end * frame],
                "step {step}, part {part}: frames differ"
            );
            assert_eq!(
                got.columns(),
                out.columns().arenas(arenas.clone()),
                "step {step}, part {part}: columns differ"
            );
            drop(got);
            client.send(&actions[arenas]).unwrap();
        }
        batch.step(&actions, &mut out.as_outputs()).unwrap();
        renderer.render(&batch, &mut frames).unwrap();
    }
}

#[test]
fn a_wrong_arena_count_or_version_is_refused_and_the_server_serves_on() {
    let run = run_name("refuse");
    let _server = serve(&run, 3, 0);
    let wrong_count = ClientBuilder::new(&run)
        .timeout(Duration::from_secs(60))
        .expected_arenas(5)
        .connect();
    assert!(
        matches!(
            wrong_count,
            Err(ConnectError::ArenaCount {
                server: 3,
                expected: 5
            })
        ),
        "{:?}",
        wrong_count.err()
    );
    let wrong_version = ClientBuilder::new(&run)
        .timeout(Duration::from_secs(10))
        .protocol_version(99)
        .connect();
    assert!(
        matches!(wrong_version, Err(ConnectError::Version { client: 99, .. })),
        "{:?}",
        wrong_version.err()
    );
    // Unharmed: a proper client is served.
    let mut client = connect(&run);
    client.recv().unwrap();
    client.send(&[[0.5, 0.0, 0.0]; 3]).unwrap();
    assert_eq!(client.recv().unwrap().step(), 1);
}

#[test]
fn a_killed_client_is_noticed_and_a_new_one_served() {
    let run = run_name("kill-client");
    let _server = serve(&run, 2, 0);
    // The first client is a separate process, killed mid-run.
    let mut first = Command::new(binary("forage-sim"))
        .args([
            "client",
            "--random",
            "--run",
            &run,
            "--connect-timeout",
            "60",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_log(&run, "connected", Duration::from_secs(60)).expect("the client connected");
    first.kill().unwrap();
    first.wait().unwrap();
    // The server notices (its liveness check runs after 200 ms of silence; how fast is
    // `forage-sim bench --ipc`'s figure, not this test's: a loaded CI box may take longer).
    wait_for_log(&run, "is gone", Duration::from_secs(60)).expect("the server noticed the kill");
    let mut client = connect(&run);
    client.recv().unwrap();
    client.send(&[[0.0; 3]; 2]).unwrap();
    client.recv().unwrap();
}

#[test]
fn a_killed_server_is_noticed_and_a_restarted_one_serves() {
    let run = run_name("kill-server");
    let mut server = serve(&run, 2, 0);
    let mut client = connect(&run);
    client.recv().unwrap();
    server.0.kill().unwrap();
    server.0.wait().unwrap();
    client.send(&[[0.0; 3]; 2]).unwrap();
    // Noticed by the liveness check (a SIGKILLed server says no goodbye); the latency is
    // `forage-sim bench --ipc`'s "death ms".
    let err = client.recv().err().expect("the server is dead");
    assert!(matches!(err, RecvError::ServerGone { .. }), "{err:?}");
    drop(client);
    // A restart after the crash needs no clean-up.
    let _again = serve(&run, 2, 0);
    let mut client = connect(&run);
    client.recv().unwrap();
}

#[test]
fn runs_with_different_names_do_not_see_each_other() {
    let (a, b) = (run_name("iso-a"), run_name("iso-b"));
    let _sa = serve(&a, 2, 0);
    let _sb = serve(&b, 3, 0);
    assert_eq!(connect(&a).shape().arenas, 2);
    assert_eq!(connect(&b).shape().arenas, 3);
    let nobody = ClientBuilder::new(&run_name("iso-none"))
        .timeout(Duration::from_millis(800))
        .connect();
    assert!(matches!(nobody, Err(ConnectError::NoServer { .. })));
}

#[test]
fn shared_memory_and_run_files_are_readable_by_their_owner_only() {
    use std::os::unix::fs::MetadataExt;
    let run = run_name("perms");
    let _server = serve(&run, 2, 0);
    let mut client = connect(&run);
    client.recv().unwrap();
    let mine = std::env::temp_dir().join(format!("{run}.uid"));
    std::fs::write(&mine, b"").unwrap();
    let uid = std::fs::metadata(&mine).unwrap().uid();
    std::fs::remove_file(&mine).unwrap();

    // Every file iceoryx2 made for this user: shared memory in /dev/shm, service and node
    // records under /tmp/iceoryx2.
    let mut files = Vec::new();
    let mut dirs = vec![std::path::PathBuf::from("/dev/shm"), "/tmp/iceoryx2".into()];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let path = entry.path();
            let Ok(meta) = entry.metadata() else { continue };
            if meta.is_dir() && path.starts_with("/tmp/iceoryx2") {
                dirs.push(path);
            } else if meta.uid() == uid
                && path
                    .file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("iox2_")
            {
                files.push((path, meta.mode()));
            }
        }
    }
    assert!(
        files.iter().any(|(p, _)| p.starts_with("/dev/shm")),
        "no shared memory found: {files:?}"
    );
    // The one exception is iceoryx2's global node counter (a u32 every user of the host
    // shares by design; it carries no data of a run).
    let open: Vec<_> = files
        .iter()
        .filter(|(p, mode)| !p.to_string_lossy().ends_with("global_mgmt") && mode & 0o077 != 0)
        .collect();
    assert!(open.is_empty(), "readable by others: {open:?}");
}

/// The frames a fresh batch of `n` arenas and `seed` shows before any step.
fn first_frames(n: usize, seed: u64) -> Vec<u8> {
    let batch = ArenaBatch::new(BatchConfig {
        num_arenas: n,
        seed,
        ..BatchConfig::default()
    })
    .unwrap();
    let mut renderer = Renderer::new(RenderConfig::default(), &batch).unwrap();
    let mut frames = vec![0u8; n * renderer.frame_bytes()];
    renderer.render(&batch, &mut frames).unwrap();
    frames
}

/// The refusal a client received, or a panic naming what came instead.
fn refusal(got: Result<forage_ipc::ReceivedStep, RecvError>) -> String {
    match got {
        Err(RecvError::Refused { why }) => why,
        Err(e) => panic!("expected a refusal, got {e:?}"),
        Ok(b) => panic!("expected a refusal, got step {}", b.step()),
    }
}

#[test]
fn a_nan_action_is_refused_over_ipc_and_changes_nothing() {
    let (n, seed) = (3, 4);
    let run = run_name("nan");
    let _server = serve(&run, n, seed);
    let mut client = connect(&run);
    client.recv().unwrap();
    let mut actions = [[0.0, 1.0, 0.0]; 3];
    actions[1][2] = f32::NAN;
    // The client checks first...
    assert!(matches!(
        client.send(&actions),
        Err(SendError::NonFinite { arena: 1, .. })
    ));
    // ...and the server checks what an unchecked client sends.
    client.send_unchecked(&actions).unwrap();
    let why = refusal(client.recv());
    assert!(why.contains("arena 1") && why.contains("NaN"), "{why}");
    wait_for_log(&run, "arena 1 got a NaN", Duration::from_secs(60))
        .expect("the server logs the refusal");
    drop(client);
    // The refused step moved no arena: the next client sees the batch as it started.
    let mut again = connect(&run);
    let first = again.recv().unwrap();
    assert!(first.frames() == first_frames(n, seed), "the batch moved");
}

#[test]
fn a_wrong_arena_count_is_refused_over_ipc_and_the_server_serves_on() {
    let run = run_name("count");
    let _server = serve(&run, 3, 0);
    let mut client = connect(&run);
    client.recv().unwrap();
    client
        .send_forged(&[[0.0; 3]; 3], |h| h.arena_count = 5)
        .unwrap();
    let why = refusal(client.recv());
    assert!(why.contains("malformed"), "{why}");
    wait_for_log(&run, "5 actions, expected 3", Duration::from_secs(60))
        .expect("the server logs the count");
    drop(client);
    let mut again = connect(&run);
    again.recv().unwrap();
    again.send(&[[0.0; 3]; 3]).unwrap();
    assert_eq!(again.recv().unwrap().step(), 1);
}

#[test]
fn split_mode_refuses_actions_for_a_part_the_run_does_not_have() {
    let run = run_name("part");
    let _server = serve_with(&run, 4, 0, &["--split", "2"]);
    let mut client = connect(&run);
    // The first observations of both parts: both wait for actions.
    assert_eq!(client.recv().unwrap().part(), 0);
    assert_eq!(client.recv().unwrap().part(), 1);
    // A part the run does not have.
    client.send_forged(&[[0.0; 3]; 2], |h| h.part = 2).unwrap();
    let why = refusal(client.recv());
    assert!(why.contains("malformed"), "{why}");
    wait_for_log(
        &run,
        "actions for part 2, which is not waiting",
        Duration::from_secs(60),
    )
    .expect("the server names the part");
}

#[test]
fn sigterm_and_sigint_make_the_server_say_goodbye_and_exit_cleanly() {
    for signal in ["TERM", "INT"] {
        let run = run_name(&format!("goodbye-{signal}"));
        let mut server = serve(&run, 2, 0);
        let mut client = connect(&run);
        client.recv().unwrap();
        let status = Command::new("kill")
            .args([&format!("-{signal}"), &server.0.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        // A goodbye, not a death noticed by the liveness check.
        let err = client.recv().err().expect("the server left");
        assert!(
            matches!(err, RecvError::ServerStopped { pid } if pid == server.0.id()),
            "SIG{signal}: {err:?}"
        );
        let exit = server.0.wait().unwrap();
        assert!(exit.success(), "SIG{signal}: the server exited with {exit}");
    }
}

#[test]
fn the_library_server_serves_on_a_thread_and_stops_after_max_steps() {
    use forage_sim::serve::{serve, ServeConfig, ServeSummary};
    let run = run_name("library");
    let config = ServeConfig {
        arenas: 2,
        run: run.clone(),
        max_steps: 3,
        progress: false,
        ..ServeConfig::default()
    };
    let server = std::thread::spawn(move || serve(&config));
    let mut client = connect(&run);
    assert_eq!(client.recv().unwrap().step(), 0);
    for step in 1..=3 {
        client.send(&[[0.0, 1.0, 0.0]; 2]).unwrap();
        assert_eq!(client.recv().unwrap().step(), step);
    }
    // The third step was the last: a goodbye follows it.
    let err = client.recv().err().expect("the server stopped");
    assert!(matches!(err, RecvError::ServerStopped { .. }), "{err:?}");
    let summary = server.join().unwrap().expect("a clean stop");
    assert_eq!(
        summary,
        ServeSummary {
            clients: 1,
            decisions: 6
        }
    );
}
