//! The host tools against a simulated car over a real Unix socket: `pacoh status`, `pacoh flash` and
//! `pacoh pull-logs` (in process, through their CLI entry point) talking to `firmware-sim serve`'s server;
//! the pulled log and `firmware-sim collect`'s logs read back as datasets by the trainer.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use firmware_sim::serve::{ServeOptions, bind, serve};
use firmware_sim::vmcu::{VirtualMcu, erased_flash};
use pacoh_core::link::client::{Link, open_port};
use pacoh_core::link::protocol::{PolicyKind, Request, Response};
use pacoh_host::cli::{Cli, run};

fn pacoh(args: &[&str]) -> anyhow::Result<()> {
    let mut v = vec!["pacoh"];
    v.extend_from_slice(args);
    run(Cli::try_parse_from(v)?)
}

fn serve_car(sock: &Path, setting: &str) -> (Arc<AtomicBool>, std::thread::JoinHandle<VirtualMcu>) {
    let listener = bind(sock).unwrap();
    let plant = firmware_sim::plant::by_name("car", Some(setting)).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let h = std::thread::spawn(move || {
        let mut mcu = VirtualMcu::new(plant, erased_flash());
        serve(&listener, &mut mcu, ServeOptions::default(), &s).unwrap();
        mcu
    });
    (stop, h)
}

#[test]
fn status_flash_episode_pull_logs_over_a_socket() {
    let dir = tempfile::tempdir().unwrap();
    let sock = dir.path().join("car.sock");
    let (stop, server) = serve_car(&sock, "slick-grippy-200g-fast");
    let port = sock.to_str().unwrap();

    pacoh(&["status", "--port", port]).unwrap();
    // Flash a random car image, then another: A, then B active.
    for (seed, name) in [(1u64, "a.img"), (2, "b.img")] {
        let img = dir.path().join(name);
        pacoh(&[
            "build-image",
            "--random",
            "--seed",
            &seed.to_string(),
            "--out",
            img.to_str().unwrap(),
        ])
        .unwrap();
        pacoh(&["flash", "--port", port, img.to_str().unwrap()]).unwrap();
    }
    let mut link = Link::new(open_port(&sock).unwrap(), 777);
    let st = link.status().unwrap();
    assert_eq!(st.active_slot, Some(1));
    assert_eq!((st.slots[0].generation, st.slots[1].generation), (1, 2));
    assert_eq!(
        (st.obs_dim, st.action_dim, st.control_period_us),
        (6, 2, 33_333)
    );

    // Two episodes of 50 steps with the exploration policy, the second started from the CLI; the server
    // runs them between reads.
    let r = link
        .request(&Request::StartEpisode {
            policy: PolicyKind::Random {
                beta: 2.0,
                scale: 0.5,
            },
            seed: 5,
            max_steps: 50,
        })
        .unwrap();
    assert_eq!(r, Response::Ack);
    while link.status().unwrap().running {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // One client at a time, as on a serial port.
    drop(link);
    pacoh(&["episode", "--port", port, "--seed", "6", "--steps", "50"]).unwrap();

    let log = dir.path().join("slick.pcohlog");
    pacoh(&["pull-logs", "--port", port, "--out", log.to_str().unwrap()]).unwrap();
    let data = pacoh_learn::data::read_paths(std::slice::from_ref(&log)).unwrap();
    assert_eq!(data.tasks.len(), 1);
    assert_eq!(data.tasks[0].label, "slick");
    assert_eq!(data.input_dim(), 8);
    assert_eq!(data.output_dim(), 6);
    let episodes = data.tasks[0].episodes.as_ref().unwrap();
    assert!(
        episodes.len() <= 100 && episodes.len() >= 2,
        "{} transitions",
        episodes.len()
    );
    assert_eq!(
        episodes.iter().filter(|&&e| e == 0).count() + episodes.iter().filter(|&&e| e == 1).count(),
        episodes.len()
    );
    // The records were released: a second pull finds nothing, and says so.
    let again = dir.path().join("again.pcohlog");
    let e = pacoh(&[
        "pull-logs",
        "--port",
        port,
        "--out",
        again.to_str().unwrap(),
    ])
    .unwrap_err();
    assert!(format!("{e:#}").contains("holds no records"), "{e:#}");
    assert!(!again.exists());

    // A bad image is refused on the host before anything is sent.
    let bad = dir.path().join("bad.img");
    std::fs::write(&bad, b"PCOH not really").unwrap();
    assert!(pacoh(&["flash", "--port", port, bad.to_str().unwrap()]).is_err());

    stop.store(true, Ordering::Relaxed);
    let mcu = server.join().unwrap();
    assert_eq!(mcu.episodes.len(), 2);
    assert_eq!(
        mcu.device().active_slot(),
        Some(pacoh_core::device::flash::Slot::B)
    );
}

#[test]
fn collected_logs_are_a_meta_training_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let plan = firmware_sim::collect::CollectPlan {
        plant: "car".into(),
        tasks: vec![
            "grippy-grippy-0g-slow".into(),
            "slick-slick-400g-fast".into(),
        ],
        episodes: 2,
        policy: PolicyKind::Random {
            beta: 2.0,
            scale: 0.5,
        },
        seed: 3,
        max_steps: Some(40),
        transitions: None,
    };
    let files = firmware_sim::collect::collect(&plan, dir.path()).unwrap();
    assert_eq!(files.len(), 2);
    let data = pacoh_learn::data::read_paths(&[dir.path().to_path_buf()]).unwrap();
    let labels: Vec<&str> = data.tasks.iter().map(|t| t.label.as_str()).collect();
    assert_eq!(labels, ["grippy-grippy-0g-slow", "slick-slick-400g-fast"]);
    for t in &data.tasks {
        let eps = t.episodes.as_ref().unwrap();
        assert!(eps.contains(&0) && eps.contains(&1));
        assert!(eps.len() <= 80);
    }
    // The same plan gives the same bytes.
    let dir2 = tempfile::tempdir().unwrap();
    firmware_sim::collect::collect(&plan, dir2.path()).unwrap();
    for f in &files {
        let name = f.file_name().unwrap();
        assert_eq!(
            std::fs::read(f).unwrap(),
            std::fs::read(dir2.path().join(name)).unwrap()
        );
    }
    // The trainer meta-trains on them.
    let priors = dir.path().join("priors.pacoh");
    pacoh(&[
        "meta-train",
        "--data",
        dir.path().to_str().unwrap(),
        "--out",
        priors.to_str().unwrap(),
        "--iterations",
        "20",
    ])
    .unwrap();
    assert!(priors.exists());
}

/// A proxy on `front` to the car on `back` that cuts the connection when the host asks the car to release
/// its log (after the host has written the pulled records to its file).
fn cut_at_release(front: &Path, back: &Path) -> std::thread::JoinHandle<()> {
    use std::io::{Read, Write};
    use std::os::unix::net::{UnixListener, UnixStream};
    let listener = UnixListener::bind(front).unwrap();
    let back = back.to_path_buf();
    std::thread::spawn(move || {
        let (mut client, _) = listener.accept().unwrap();
        let mut car = UnixStream::connect(&back).unwrap();
        client
            .set_read_timeout(Some(std::time::Duration::from_millis(5)))
            .unwrap();
        car.set_read_timeout(Some(std::time::Duration::from_millis(5)))
            .unwrap();
        let mut frames = pacoh_core::link::protocol::FrameReader::new();
        let mut buf = [0u8; 4096];
        loop {
            if let Ok(n) = client.read(&mut buf) {
                if n == 0 {
                    return;
                }
                for &b in &buf[..n] {
                    if let Some(Ok(frame)) = frames.push(b)
                        && let Ok((_, Request::ReleaseLogs { .. })) =
                            pacoh_core::link::protocol::decode_frame::<Request<'_>>(frame)
                    {
                        // The link drops: neither side hears from the other again.
                        return;
                    }
                }
                car.write_all(&buf[..n]).unwrap();
            }
            if let Ok(n) = car.read(&mut buf)
                && n > 0
            {
                let _ = client.write_all(&buf[..n]);
            }
        }
    })
}

#[test]
fn a_pull_whose_link_drops_after_the_file_is_written_says_what_it_saved() {
    let dir = tempfile::tempdir().unwrap();
    let sock = dir.path().join("car.sock");
    let (stop, server) = serve_car(&sock, "default");
    let port = sock.to_str().unwrap();
    pacoh(&["episode", "--port", port, "--seed", "1"]).unwrap();
    let proxy = dir.path().join("proxy.sock");
    let cutter = cut_at_release(&proxy, &sock);
    let out = dir.path().join("default.pcohlog");
    let e = pacoh(&[
        "pull-logs",
        "--port",
        proxy.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--timeout",
        "0.05",
        "--retries",
        "1",
    ])
    .unwrap_err();
    cutter.join().unwrap();
    let msg = format!("{e:#}");
    assert!(
        msg.contains("saved") && msg.contains("still there"),
        "{msg}"
    );
    // The file holds every record, and the car still holds them too.
    let saved = pacoh_learn::data::read_paths(std::slice::from_ref(&out)).unwrap();
    let mut link = Link::new(open_port(&sock).unwrap(), 9);
    let st = link.status().unwrap();
    assert_eq!(st.log_oldest, 0, "nothing was released");
    assert_eq!(saved.n_points(), (st.log_next - st.log_oldest) as usize);
    stop.store(true, Ordering::Relaxed);
    drop(link);
    server.join().unwrap();
}
