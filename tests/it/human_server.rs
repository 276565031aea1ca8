//! `uail drive-ui` as a process: the token, loopback-only listening, refusal
//! of malformed messages, no file access outside the dataset, and a kill
//! mid-episode.
#![cfg(feature = "ui")]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use tokio_tungstenite::tungstenite::{self, stream::MaybeTlsStream, Message, WebSocket};
use uail::dataset::{Dataset, Manifest};
use uail::human::load_logs;

struct Server {
    child: Child,
    port: u16,
    token: String,
    host: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uail-ui-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn start(data: &Path, extra: &[&str]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_uail"))
        .args(["drive-ui", "--port", "0", "--town", "town2", "--npcs", "5"])
        .arg("--data")
        .arg(data)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let line = rx
        .recv_timeout(Duration::from_secs(120))
        .expect("the server printed no URL");
    // http://HOST:PORT/?token=TOKEN
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no URL in `{line}`"));
    let rest = url.trim_start_matches("http://");
    let (hostport, query) = rest.split_once("/?token=").unwrap();
    let (host, port) = hostport.rsplit_once(':').unwrap();
    Server {
        child,
        port: port.parse().unwrap(),
        token: query.to_string(),
        host: host.to_string(),
    }
}

fn get(port: u16, path: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).unwrap();
    let head_end = buf.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&buf[..head_end]).to_string();
    let status = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (status, buf[head_end + 4..].to_vec())
}

type Socket = WebSocket<MaybeTlsStream<TcpStream>>;

fn connect(server: &Server, token: &str) -> Result<Socket, tungstenite::Error> {
    let url = format!("ws://127.0.0.1:{}/ws?token={token}", server.port);
    let (socket, _) = tungstenite::connect(url)?;
    if let MaybeTlsStream::Plain(s) = socket.get_ref() {
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    }
    Ok(socket)
}

/// Reads messages until one of type `kind` arrives; returns it.
fn read_until(socket: &mut Socket, kind: &str) -> serde_json::Value {
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        match socket.read().unwrap() {
            Message::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
                if v["type"] == kind {
                    return v;
                }
            }
            _ => continue,
        }
    }
    panic!("no `{kind}` message");
}

/// Every path under `dir`, sorted.
fn listing(dir: &Path) -> Vec<PathBuf> {
    crate::common::snapshot(dir)
        .into_iter()
        .map(|(path, _)| path)
        .collect()
}

#[test]
fn the_token_is_required_and_only_loopback_listens() {
    let root = temp_dir("token");
    let server = start(&root.join("data"), &[]);
    assert_eq!(server.host, "127.0.0.1");
    assert_eq!(server.token.len(), 32);
    let t = &server.token;
    assert_eq!(get(server.port, "/").0, 403);
    assert_eq!(get(server.port, "/?token=").0, 403);
    assert_eq!(
        get(server.port, "/?token=0123456789abcdef0123456789abcdef").0,
        403
    );
    let (status, body) = get(server.port, &format!("/?token={t}"));
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&body).contains("<canvas"));
    assert_eq!(get(server.port, "/map.bin").0, 403);
    let (status, map) = get(server.port, &format!("/map.bin?token={t}"));
    assert_eq!((status, &map[..8]), (200, &b"UAILMAP1"[..]));
    for path in [
        "/../../etc/passwd",
        "/manifest.json",
        "/episodes/000000.npz",
    ] {
        assert_eq!(
            get(server.port, &format!("{path}?token={t}")).0,
            404,
            "{path}"
        );
    }
    for bad in ["", "wrong"] {
        match connect(&server, bad) {
            Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 403),
            other => panic!("websocket with token `{bad}`: {:?}", other.map(|_| ())),
        }
    }
    assert!(connect(&server, t).is_ok());
    // A page of another site that learnt the token still cannot open the socket.
    let url = format!("ws://127.0.0.1:{}/ws?token={t}", server.port);
    for (origin, allowed) in [
        ("http://evil.example".to_string(), false),
        (format!("http://127.0.0.1:{}", server.port), true),
    ] {
        use tungstenite::client::IntoClientRequest;
        let mut request = url.as_str().into_client_request().unwrap();
        request
            .headers_mut()
            .insert("origin", origin.parse().unwrap());
        match tungstenite::connect(request) {
            Ok(_) => assert!(allowed, "origin {origin} was let in"),
            Err(tungstenite::Error::Http(r)) => {
                assert!(!allowed, "origin {origin} refused");
                assert_eq!(r.status(), 403);
            }
            Err(e) => panic!("origin {origin}: {e}"),
        }
    }
    // Bound to 127.0.0.1 only: another loopback address is not served.
    assert!(TcpStream::connect(("127.0.0.2", server.port)).is_err());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn malformed_messages_get_errors_and_nothing_outside_the_dataset_is_touched() {
    let root = temp_dir("hostile");
    let data = root.join("data");
    let server = start(&data, &[]);
    let before = listing(&root);
    let mut ws = connect(&server, &server.token).unwrap();
    let status = read_until(&mut ws, "status");
    assert_eq!(status["status"]["expert"], "person");
    let bad: Vec<(Message, &str)> = vec![
        (Message::text("not json"), "malformed"),
        (Message::binary(vec![0u8, 1, 2]), "binary"),
        (Message::text(r#"{"type":"explode"}"#), "unknown variant"),
        (
            Message::text(r#"{"type":"train","out":"../../outside"}"#),
            "unknown field",
        ),
        (
            Message::text(r#"{"type":"input","steer":7,"throttle":0,"active":true,"seq":1}"#),
            "steer",
        ),
        (
            Message::text(r#"{"type":"input","steer":0,"throttle":0,"active":1,"seq":1}"#),
            "invalid type",
        ),
        (
            Message::text(format!(
                r#"{{"type":"ping","t":0,"x":"{}"}}"#,
                "a".repeat(6000)
            )),
            "longer than",
        ),
        (
            Message::text(r#"{"type":"mode","mode":"gate","gate":"../../etc/passwd"}"#),
            "unknown gate",
        ),
        (
            Message::text(r#"{"type":"mode","mode":"uail"}"#),
            "needs a model",
        ),
        (
            Message::text(r#"{"type":"mode","mode":"demonstrate","eta":-1}"#),
            "eta",
        ),
        (
            Message::text(r#"{"type":"train","epochs":100000}"#),
            "epochs",
        ),
    ];
    for (message, says) in bad {
        ws.send(message).unwrap();
        let error = read_until(&mut ws, "error");
        let text = error["message"].as_str().unwrap();
        assert!(text.contains(says), "expected `{says}` in `{text}`");
    }
    // Still serving.
    ws.send(Message::text(r#"{"type":"ping","t":42}"#)).unwrap();
    assert_eq!(read_until(&mut ws, "pong")["t"], 42.0);
    drop(ws);
    drop(server);
    let after = listing(&root);
    let outside: Vec<_> = after
        .iter()
        .filter(|p| !p.starts_with(&data) && !before.contains(p))
        .collect();
    assert!(outside.is_empty(), "{outside:?}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn killing_the_server_mid_episode_loses_at_most_the_episode_in_flight() {
    let root = temp_dir("kill");
    let data = root.join("data");
    let mut server = start(
        &data,
        &["--simulated-expert", "--autostart", "--speed", "25"],
    );
    let deadline = Instant::now() + Duration::from_secs(180);
    let listed = loop {
        let n = Manifest::load(&data).map(|m| m.episodes.len()).unwrap_or(0);
        if n >= 2 || Instant::now() > deadline {
            break n;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(listed >= 2, "only {listed} episodes recorded");
    server.child.kill().unwrap(); // SIGKILL, mid-episode
    server.child.wait().unwrap();
    let dataset = Dataset::load(&data).unwrap();
    let manifest = Manifest::load(&data).unwrap();
    assert!(dataset.episodes().len() >= listed);
    assert_eq!(dataset.episodes().len(), manifest.episodes.len());
    // Every listed episode has its log, with one record per visited frame.
    let logs = load_logs(&data).unwrap();
    assert_eq!(logs.len(), manifest.episodes.len());
    for (log, entry) in logs.iter().zip(&manifest.episodes) {
        assert_eq!(log.frames.len(), entry.visited);
        assert_eq!(
            log.frames.iter().filter(|f| f.labelled).count(),
            entry.frames
        );
    }
    let _ = std::fs::remove_dir_all(&root);
}

/// Runs `uail drive-ui` expecting it to refuse to start; returns its stderr.
/// (`--port 0 --town town2 --npcs 5` unless `extra` names them.)
fn refused_at_startup(data: &Path, extra: &[&str]) -> String {
    let mut command = Command::new(env!("CARGO_BIN_EXE_uail"));
    command.arg("drive-ui");
    for (flag, value) in [("--port", "0"), ("--town", "town2"), ("--npcs", "5")] {
        if !extra.contains(&flag) {
            command.args([flag, value]);
        }
    }
    let mut child = command
        .arg("--data")
        .arg(data)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("drive-ui {extra:?} started instead of refusing");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{extra:?}: {stderr}");
    assert!(
        out.stdout.is_empty(),
        "{extra:?} printed {}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(!stderr.contains("panicked"), "{extra:?}: {stderr}");
    stderr
}

#[test]
fn unbounded_flags_are_refused_before_anything_starts() {
    let root = temp_dir("flags");
    let data = root.join("data");
    let huge = u64::MAX.to_string();
    for (extra, says) in [
        (vec!["--samples", huge.as_str()], "--samples"),
        (vec!["--samples", "100000000"], "--samples"),
        (vec!["--window", huge.as_str()], "--window"),
        (vec!["--train-epochs", "0"], "--train-epochs"),
        (vec!["--train-epochs", "10000"], "--train-epochs"),
        (vec!["--speed", "0"], "--speed"),
        (vec!["--eta", "NaN"], "--eta"),
        (vec!["--npcs", "1000"], "--npcs"),
    ] {
        let mut args = extra.clone();
        args.extend(["--simulated-expert", "--autostart", "--speed", "100"]);
        if extra[0] == "--speed" {
            args.truncate(extra.len() + 2);
        }
        let stderr = refused_at_startup(&data, &args);
        assert!(stderr.contains(says), "{extra:?}: {stderr}");
        assert!(!data.exists(), "{extra:?} created {}", data.display());
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_busy_port_or_a_bad_town_leaves_no_dataset_behind() {
    let root = temp_dir("nostart");
    let data = root.join("data");
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = busy.local_addr().unwrap().port().to_string();
    let stderr = refused_at_startup(&data, &["--port", &port]);
    assert!(stderr.contains(&port), "{stderr}");
    assert!(!data.exists(), "a busy port left {}", data.display());
    let stderr = refused_at_startup(&data, &["--town", "town9"]);
    assert!(stderr.contains("town9"), "{stderr}");
    assert!(!data.exists(), "a bad town left {}", data.display());
    let stderr = refused_at_startup(&data, &["--mode", "uail"]);
    assert!(stderr.contains("needs a model"), "{stderr}");
    assert!(!data.exists(), "a refused mode left {}", data.display());
    drop(busy);
    // The rerun is not blocked by anything the refused starts left.
    let server = start(&data, &[]);
    assert!(connect(&server, &server.token).is_ok());
    drop(server);
    assert!(Manifest::load(&data).is_ok());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_dataset_drive_ui_cannot_append_to_is_refused_at_startup_untouched() {
    use uail::dataset::{DatasetWriter, Episode, Frame};
    use uail::env::Observation;
    let root = temp_dir("pointlane");
    let data = root.join("pl");
    let mut writer = DatasetWriter::create_recording(&data, None, Some(1)).unwrap();
    let mut episode = Episode::new(0);
    for step in 0..3 {
        episode.push(Frame::expert(
            Observation::from_features(vec![0.0; 3]),
            vec![0.0],
            step,
        ));
    }
    writer.append(&episode).unwrap();
    writer.finish().unwrap();
    let before = listing(&data);
    let manifest = std::fs::read(data.join("manifest.json")).unwrap();
    let stderr = refused_at_startup(&data, &["--simulated-expert", "--autostart"]);
    assert!(
        stderr.contains("3 features") && stderr.contains("28 features"),
        "{stderr}"
    );
    assert_eq!(listing(&data), before);
    assert_eq!(std::fs::read(data.join("manifest.json")).unwrap(), manifest);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_failed_append_is_reported_on_the_terminal_and_the_page_and_kept() {
    let root = temp_dir("aside");
    let data = root.join("data");
    let mut child = Command::new(env!("CARGO_BIN_EXE_uail"))
        .args(["drive-ui", "--port", "0", "--town", "town2", "--npcs", "5"])
        .arg("--data")
        .arg(&data)
        .args([
            "--simulated-expert",
            "--speed",
            "100",
            "--train-epochs",
            "7",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no URL in `{line}`"));
    let (hostport, token) = url
        .trim_start_matches("http://")
        .split_once("/?token=")
        .unwrap();
    let port: u16 = hostport.rsplit_once(':').unwrap().1.parse().unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut server = Server {
        child,
        port,
        token: token.to_string(),
        host: String::new(),
    };
    // Episode 0's file cannot be put in place.
    std::fs::create_dir_all(data.join("episodes").join("000000.npz")).unwrap();
    let mut ws = connect(&server, &server.token).unwrap();
    // The page starts from --train-epochs.
    assert_eq!(read_until(&mut ws, "status")["train_epochs"], 7);
    ws.send(Message::text(r#"{"type":"start"}"#)).unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    ws.send(Message::text(r#"{"type":"end_episode"}"#)).unwrap();
    let error = read_until(&mut ws, "error");
    let text = error["message"].as_str().unwrap().to_string();
    assert!(text.contains("kept in"), "{text}");
    let mut terminal = Vec::new();
    while !terminal
        .iter()
        .any(|l: &String| l.contains("could not be added") && l.contains("kept in"))
    {
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(line) => terminal.push(line),
            Err(_) => panic!("the terminal did not hear of it: {terminal:?}"),
        }
    }
    let kept = data.join("human").join("unsaved").join("000000");
    let aside = Dataset::load(&kept).unwrap();
    assert_eq!(aside.episodes().len(), 1);
    assert!(!aside.is_empty());
    // Still serving a live session.
    ws.send(Message::text(r#"{"type":"ping","t":7}"#)).unwrap();
    assert_eq!(read_until(&mut ws, "pong")["t"], 7.0);
    drop(ws);
    let _ = server.child.kill();
    let _ = std::fs::remove_dir_all(&root);
}
