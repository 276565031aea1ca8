//! The web server of `uail drive-ui`: one page, one map, one WebSocket, all
//! behind a random token; the session runs in its own thread at the
//! simulation rate.

use std::collections::HashMap;
use std::future::IntoFuture;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use tokio::sync::broadcast;

use super::input::InputCell;
use super::protocol::{ClientMessage, ServerMessage, MAX_MESSAGE_BYTES};
use super::session::{Mode, Session, SessionConfig};
use super::train::{panic_text, TrainProgress, Training, MAX_EPOCHS};
use crate::drive::Town;
use crate::{Error, Result};

/// The page, embedded in the binary.
pub const PAGE: &str = include_str!("page/index.html");

/// The fastest `speed` (simulated seconds per wall-clock second).
pub const MAX_SPEED: f64 = 100.0;

/// How the server runs.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerConfig {
    /// The session.
    pub session: SessionConfig,
    /// Address to listen on (127.0.0.1 unless told otherwise).
    pub bind: IpAddr,
    /// Port (0: any free port).
    pub port: u16,
    /// Simulated seconds per wall-clock second (1 is real time).
    pub speed: f64,
    /// Start driving without waiting for the page's Start.
    pub autostart: bool,
    /// Epochs of "train on what I drove" unless the page asks otherwise.
    pub train_epochs: usize,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            session: SessionConfig::default(),
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            port: 8765,
            speed: 1.0,
            autostart: false,
            train_epochs: 30,
        }
    }
}

impl ServerConfig {
    /// Checks every field (the session's too), so a value that cannot be
    /// honoured is an error before anything starts or is written.
    pub fn validate(&self) -> Result<()> {
        if !(self.speed > 0.0 && self.speed <= MAX_SPEED) {
            return Err(Error::invalid(
                "speed",
                self.speed,
                "must be above 0 and at most 100",
            ));
        }
        if !(1..=MAX_EPOCHS).contains(&self.train_epochs) {
            return Err(Error::invalid(
                "train_epochs",
                self.train_epochs,
                "must be between 1 and 500 (what the page allows)",
            ));
        }
        self.session.validate()
    }
}

/// A fresh random token: 128 bits from the operating system, in hex.
/// (Security, not simulation: it must not be reproducible from a seed.)
pub fn random_token() -> Result<String> {
    let mut bytes = [0u8; 16];
    getrandom::fill(&mut bytes).map_err(|e| Error::System {
        what: "no randomness for the access token",
        source: Box::new(e),
    })?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Compares a presented token with the expected one in time independent of
/// where they differ.
pub fn token_matches(given: Option<&str>, expected: &str) -> bool {
    let Some(given) = given else { return false };
    let (a, b) = (given.as_bytes(), expected.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Whether a WebSocket upgrade may proceed, judged by its `Origin` and `Host`
/// headers. A browser always sends `Origin`: it must name this very server
/// (`http://` + the `Host` the page was loaded from), so a page from another
/// site cannot open the socket even if it learnt the token (a defence against
/// cross-site WebSocket hijacking and DNS rebinding beside the token).
/// Clients that are not browsers send no `Origin` and are judged by the token
/// alone.
pub fn origin_allowed(origin: Option<&str>, host: Option<&str>) -> bool {
    match (origin, host) {
        (None, _) => true,
        (Some(origin), Some(host)) => origin
            .strip_prefix("http://")
            .is_some_and(|o| o.eq_ignore_ascii_case(host)),
        (Some(_), None) => false,
    }
}

/// The town's ground raster for the page: `UAILMAP1`, then little-endian
/// u32 width, u32 height, f32 origin x, f32 origin y, f32 cell size, then
/// one ground code per cell, row 0 (south) first.
pub fn map_bytes(town: &Town) -> Vec<u8> {
    let r = &town.raster;
    let mut out = Vec::with_capacity(28 + r.cells.len());
    out.extend_from_slice(b"UAILMAP1");
    out.extend_from_slice(&(r.width as u32).to_le_bytes());
    out.extend_from_slice(&(r.height as u32).to_le_bytes());
    out.extend_from_slice(&(r.origin.x as f32).to_le_bytes());
    out.extend_from_slice(&(r.origin.y as f32).to_le_bytes());
    out.extend_from_slice(&(r.resolution as f32).to_le_bytes());
    out.extend_from_slice(&r.cells);
    out
}

enum Command {
    Start,
    Pause,
    EndEpisode,
    Mode(Mode, Option<String>, Option<f64>),
    Train(Option<usize>, Option<Mode>),
}

#[derive(Default)]
struct Latest {
    status: String,
    episode: Option<String>,
    train: Option<String>,
}

struct Shared {
    token: String,
    input: InputCell,
    commands: Mutex<mpsc::Sender<Command>>,
    events: broadcast::Sender<Utf8Bytes>,
    latest: Mutex<Latest>,
    map: Vec<u8>,
}

/// Runs `uail drive-ui` until Ctrl-C: prints the URL, serves the page and
/// drives the session.
///
/// Everything that can be checked is checked before anything is written:
/// the flags, the port (bound first), the town, the model and whether the
/// dataset directory can take drive-ui's frames. A session that stops for any
/// reason while serving is reported on the terminal and to the page, and the
/// server then exits with that error.
pub fn run(cfg: ServerConfig) -> Result<()> {
    cfg.validate()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| Error::System {
            what: "cannot start the async runtime",
            source: Box::new(e),
        })?;
    runtime.block_on(serve(cfg))
}

/// How the session thread ended: `None` when told to stop, else why it stopped.
type Ending = Option<String>;

/// Runs the session thread's `body`, catching a panic. Unless it ended
/// because `stop` was set, why it ended is told to every page (the terminal
/// hears it from [`run`]'s error) and returned.
fn guarded(
    events: &broadcast::Sender<Utf8Bytes>,
    stop: &AtomicBool,
    body: impl FnOnce() -> Result<()>,
) -> Ending {
    let ending = match std::panic::catch_unwind(std::panic::AssertUnwindSafe(body)) {
        Ok(Ok(())) if stop.load(Ordering::SeqCst) => None,
        Ok(Ok(())) => Some("the session stopped".into()),
        Ok(Err(e)) => Some(e.to_string()),
        Err(payload) => Some(format!(
            "the session failed: {}",
            panic_text(payload.as_ref())
        )),
    };
    if let Some(reason) = &ending {
        let _ = events.send(
            ServerMessage::error(format!("{reason}; the server stops (see its terminal)")).into(),
        );
    }
    ending
}

async fn serve(cfg: ServerConfig) -> Result<()> {
    let token = random_token()?;
    // The port first: a busy one is refused before the dataset is touched.
    let addr = SocketAddr::new(cfg.bind, cfg.port);
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|source| Error::Io {
            path: addr.to_string().into(),
            source,
        })?;
    let local = listener.local_addr().map_err(|source| Error::Io {
        path: addr.to_string().into(),
        source,
    })?;
    let input = InputCell::new();
    let (tx, rx) = mpsc::channel();
    let (events, _) = broadcast::channel(64);
    let (ready_tx, ready_rx) = mpsc::channel();
    let (ended_tx, mut ended_rx) = tokio::sync::oneshot::channel::<Ending>();
    let stop = Arc::new(AtomicBool::new(false));

    // The session lives on its own thread (burn models are not Sync).
    let thread = {
        let input = input.clone();
        let cfg = cfg.clone();
        let stop = Arc::clone(&stop);
        let events = events.clone();
        std::thread::Builder::new()
            .name("uail-session".into())
            .spawn(move || {
                let ending = guarded(&events, &stop, || {
                    session_thread(cfg, input, rx, events.clone(), ready_tx, Arc::clone(&stop))
                });
                let _ = ended_tx.send(ending.clone());
                ending
            })
            .map_err(|e| Error::System {
                what: "cannot start the session thread",
                source: Box::new(e),
            })?
    };
    let (map, status) = match ready_rx.recv() {
        Ok(Ok(ready)) => ready,
        Ok(Err(e)) => {
            let _ = thread.join();
            return Err(e);
        }
        Err(_) => {
            let reason = match thread.join() {
                Ok(Some(reason)) => reason,
                Ok(None) => "the session thread stopped while starting".into(),
                Err(payload) => panic_text(payload.as_ref()),
            };
            return Err(Error::Internal {
                what: "drive-ui",
                reason,
            });
        }
    };
    let shared = Arc::new(Shared {
        token: token.clone(),
        input,
        commands: Mutex::new(tx),
        events,
        latest: Mutex::new(Latest {
            status,
            ..Latest::default()
        }),
        map,
    });
    // The session thread publishes through the broadcast channel; keep the
    // latest status / episode / training messages for pages that connect later.
    {
        let shared = Arc::clone(&shared);
        let mut rx = shared.events.subscribe();
        tokio::spawn(async move {
            loop {
                match rx.recv().await {
                    Ok(text) => {
                        let s = text.as_str();
                        if let Ok(mut latest) = shared.latest.lock() {
                            if s.starts_with(r#"{"type":"status""#) {
                                latest.status = s.to_string();
                            } else if s.starts_with(r#"{"type":"episode""#) {
                                latest.episode = Some(s.to_string());
                            } else if s.starts_with(r#"{"type":"train""#) {
                                latest.train = Some(s.to_string());
                            }
                        }
                    }
                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => break,
                }
            }
        });
    }

    if !cfg.bind.is_loopback() {
        eprintln!(
            "warning: listening on {local}, reachable from other machines; anyone with the URL can drive and write to {}",
            cfg.session.dir.display()
        );
    }
    let host = match local.ip() {
        IpAddr::V6(ip) => format!("[{ip}]"),
        IpAddr::V4(ip) => ip.to_string(),
    };
    // The URL carries the token: without it nobody can drive, so a standard
    // output that cannot take it is an error (not println!'s panic).
    {
        use std::io::Write as _;
        let mut out = std::io::stdout().lock();
        writeln!(
            out,
            "uail drive-ui: open http://{host}:{}/?token={token}  (dataset {}; Ctrl-C stops and keeps the episode in flight)",
            local.port(),
            cfg.session.dir.display()
        )
        .and_then(|()| out.flush())
        .map_err(|source| Error::Io {
            path: "standard output".into(),
            source,
        })?;
    }

    let app = Router::new()
        .route("/", get(page))
        .route("/map.bin", get(map_bin))
        .route("/ws", get(websocket))
        .with_state(Arc::clone(&shared));
    let (quit, mut quitting) = tokio::sync::watch::channel(false);
    let mut serving = tokio::spawn(
        axum::serve(listener, app)
            .with_graceful_shutdown(async move {
                let _ = quitting.changed().await;
            })
            .into_future(),
    );
    let mut failed: Ending = None;
    let served = tokio::select! {
        r = &mut serving => r,
        _ = tokio::signal::ctrl_c() => {
            let _ = quit.send(true);
            // Open pages get two seconds to close.
            match tokio::time::timeout(Duration::from_secs(2), &mut serving).await {
                Ok(r) => r,
                Err(_) => Ok(Ok(())),
            }
        }
        ending = &mut ended_rx => {
            // The session stopped on its own: the pages were told; give them
            // a moment to read it, then stop serving a dead session.
            failed = Some(ending.ok().flatten().unwrap_or_else(|| "the session stopped".into()));
            tokio::time::sleep(Duration::from_millis(500)).await;
            let _ = quit.send(true);
            match tokio::time::timeout(Duration::from_secs(2), &mut serving).await {
                Ok(r) => r,
                Err(_) => Ok(Ok(())),
            }
        }
    };
    stop.store(true, Ordering::SeqCst);
    drop(shared);
    let joined = tokio::task::spawn_blocking(move || thread.join()).await;
    if failed.is_none() {
        // The session may have failed while the server was stopping.
        if let Ok(Ok(Some(reason))) = joined {
            failed = Some(reason);
        }
    }
    if let Some(reason) = failed {
        return Err(Error::State(format!(
            "drive-ui stopped: {reason} (episodes recorded so far are in {})",
            cfg.session.dir.display()
        )));
    }
    match served {
        Ok(r) => r.map_err(|source| Error::Io {
            path: local.to_string().into(),
            source,
        }),
        Err(e) => Err(Error::System {
            what: "the web server stopped",
            source: Box::new(e),
        }),
    }
}

type Query_ = Query<HashMap<String, String>>;

fn refused() -> Response {
    (StatusCode::FORBIDDEN, "missing or wrong token\n").into_response()
}

async fn page(State(shared): State<Arc<Shared>>, Query(q): Query_) -> Response {
    if !token_matches(q.get("token").map(String::as_str), &shared.token) {
        return refused();
    }
    ([(header::CACHE_CONTROL, "no-store")], Html(PAGE)).into_response()
}

async fn map_bin(State(shared): State<Arc<Shared>>, Query(q): Query_) -> Response {
    if !token_matches(q.get("token").map(String::as_str), &shared.token) {
        return refused();
    }
    (
        [(header::CONTENT_TYPE, "application/octet-stream")],
        shared.map.clone(),
    )
        .into_response()
}

async fn websocket(
    ws: WebSocketUpgrade,
    State(shared): State<Arc<Shared>>,
    Query(q): Query_,
    headers: HeaderMap,
) -> Response {
    if !token_matches(q.get("token").map(String::as_str), &shared.token) {
        return refused();
    }
    let text = |name| {
        headers
            .get(name)
            .and_then(|v: &HeaderValue| v.to_str().ok())
    };
    if !origin_allowed(text(header::ORIGIN), text(header::HOST)) {
        return (
            StatusCode::FORBIDDEN,
            "the page's origin is not this server\n",
        )
            .into_response();
    }
    ws.max_message_size(MAX_MESSAGE_BYTES * 4)
        .on_upgrade(move |socket| client(socket, shared))
}

enum Event {
    Incoming(Option<std::result::Result<Message, axum::Error>>),
    Outgoing(std::result::Result<Utf8Bytes, broadcast::error::RecvError>),
}

async fn client(mut socket: WebSocket, shared: Arc<Shared>) {
    let mut rx = shared.events.subscribe();
    let greeting: Vec<String> = match shared.latest.lock() {
        Ok(l) => [Some(l.status.clone()), l.episode.clone(), l.train.clone()]
            .into_iter()
            .flatten()
            .collect(),
        Err(_) => Vec::new(),
    };
    for text in greeting {
        if socket.send(Message::Text(text.into())).await.is_err() {
            return;
        }
    }
    loop {
        let event = tokio::select! {
            m = socket.recv() => Event::Incoming(m),
            b = rx.recv() => Event::Outgoing(b),
        };
        let reply = match event {
            Event::Incoming(None | Some(Err(_)) | Some(Ok(Message::Close(_)))) => break,
            Event::Incoming(Some(Ok(Message::Text(text)))) => handle(&shared, text.as_str()),
            Event::Incoming(Some(Ok(Message::Binary(_)))) => Some(ServerMessage::error(
                "binary messages are not accepted; send JSON text",
            )),
            Event::Incoming(Some(Ok(_))) => None,
            Event::Outgoing(Ok(text)) => {
                if socket.send(Message::Text(text)).await.is_err() {
                    break;
                }
                None
            }
            Event::Outgoing(Err(broadcast::error::RecvError::Lagged(_))) => None,
            Event::Outgoing(Err(broadcast::error::RecvError::Closed)) => break,
        };
        if let Some(reply) = reply {
            if socket.send(Message::Text(reply.into())).await.is_err() {
                break;
            }
        }
    }
    // Nobody at the controls any more.
    shared.input.release();
}

/// Handles one text message; returns the direct reply, if any.
fn handle(shared: &Shared, text: &str) -> Option<String> {
    let message = match ClientMessage::parse(text) {
        Ok(m) => m,
        Err(e) => return Some(ServerMessage::error(e)),
    };
    let command = match message {
        ClientMessage::Input { .. } => {
            let input = message.as_input()?;
            return shared
                .input
                .set(input)
                .err()
                .map(|e| ServerMessage::error(e.to_string()));
        }
        ClientMessage::Ping { t } => return Some(ServerMessage::Pong { t }.to_json()),
        ClientMessage::Start => Command::Start,
        ClientMessage::Pause => Command::Pause,
        ClientMessage::EndEpisode => Command::EndEpisode,
        ClientMessage::Mode { mode, gate, eta } => Command::Mode(mode, gate, eta),
        ClientMessage::Train { epochs, then } => Command::Train(epochs, then),
    };
    let sent = shared
        .commands
        .lock()
        .ok()
        .map(|tx| tx.send(command).is_ok())
        .unwrap_or(false);
    (!sent).then(|| ServerMessage::error("the session has stopped"))
}

type Ready = Result<(Vec<u8>, String)>;

fn session_thread(
    cfg: ServerConfig,
    input: InputCell,
    commands: mpsc::Receiver<Command>,
    events: broadcast::Sender<Utf8Bytes>,
    ready: mpsc::Sender<Ready>,
    stop: Arc<AtomicBool>,
) -> Result<()> {
    let mut session = match Session::new(cfg.session.clone(), input) {
        Ok(s) => s,
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    let dt = session.env().dt();
    let status = |session: &Session, running: bool| {
        ServerMessage::Status {
            status: session.status(),
            running,
            gates: crate::aggregation::gate_names().collect(),
            dt,
            speed: cfg.speed,
            train_epochs: cfg.train_epochs,
        }
        .to_json()
    };
    let mut running = cfg.autostart;
    let _ = ready.send(Ok((
        map_bytes(session.env().town()),
        status(&session, running),
    )));
    let send = |json: String| {
        let _ = events.send(json.into());
    };
    // Errors go to the page and to the terminal (an episode that could not
    // be recorded says there where it was kept).
    let report = |message: String| {
        eprintln!("drive-ui: {message}");
        send(ServerMessage::error(message));
    };
    let period = Duration::from_secs_f64(dt / cfg.speed);
    let clock = Instant::now();
    let mut next = Instant::now();
    let mut training: Option<Training> = None;
    let mut last_progress = TrainProgress::default();
    let mut pending_then: Option<Mode> = None;
    while !stop.load(Ordering::SeqCst) {
        // Commands, until the next frame is due.
        let wait = if running {
            next.saturating_duration_since(Instant::now())
        } else {
            Duration::from_millis(50)
        };
        match commands.recv_timeout(wait) {
            Ok(command) => {
                let outcome = match command {
                    Command::Start => {
                        running = true;
                        next = Instant::now();
                        Ok(())
                    }
                    Command::Pause => {
                        running = false;
                        Ok(())
                    }
                    Command::EndEpisode => session.end_episode("ended"),
                    Command::Mode(mode, gate, eta) => session.set_mode(mode, gate, eta),
                    Command::Train(epochs, then) => {
                        if training.is_some() {
                            Err(Error::State("a training run is already in progress".into()))
                        } else {
                            let epochs = epochs.unwrap_or(cfg.train_epochs);
                            // End the episode in flight so it is trained on.
                            session.end_episode("ended").and_then(|()| {
                                Training::spawn(
                                    session.dir().to_path_buf(),
                                    epochs,
                                    cfg.session.seed,
                                )
                                .map(|t| {
                                    training = Some(t);
                                    pending_then = then;
                                })
                            })
                        }
                    }
                };
                if let Err(e) = outcome {
                    report(e.to_string());
                }
                send(status(&session, running));
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if let Some(t) = training.as_mut() {
            let progress = t.progress();
            if progress != last_progress {
                send(ServerMessage::Train(progress.clone()).to_json());
                last_progress = progress;
            }
            if let Some(outcome) = t.poll() {
                let progress = t.progress();
                send(ServerMessage::Train(progress.clone()).to_json());
                last_progress = progress;
                training = None;
                match outcome
                    .and_then(|(model, stem)| session.set_model(model, &stem, pending_then))
                {
                    Ok(()) => {}
                    Err(e) => report(format!("training: {e}")),
                }
                send(status(&session, running));
            }
        }
        // Training is polled on every pass; a frame only when it is due.
        if !running || Instant::now() < next {
            continue;
        }
        match session.ensure_episode() {
            Ok(Some(info)) => send(ServerMessage::Episode(info).to_json()),
            Ok(None) => {}
            Err(e) => {
                running = false;
                report(e.to_string());
                send(status(&session, running));
                continue;
            }
        }
        let now_ms = clock.elapsed().as_secs_f64() * 1000.0;
        match session.tick(now_ms) {
            Ok(report) => {
                let done = report.done.is_some();
                send(ServerMessage::State(report).to_json());
                if done {
                    send(status(&session, running));
                }
            }
            Err(e) => {
                running = false;
                report(e.to_string());
                send(status(&session, running));
            }
        }
        next += period;
        let now = Instant::now();
        if next < now {
            next = now;
        }
    }
    // The episode in flight is recorded (or kept aside, the error says where).
    session.end_episode("shutdown")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_this_servers_own_origin_may_open_the_socket() {
        let host = Some("127.0.0.1:8080");
        assert!(origin_allowed(None, host), "non-browser clients send none");
        assert!(origin_allowed(Some("http://127.0.0.1:8080"), host));
        assert!(origin_allowed(
            Some("http://LOCALHOST:1"),
            Some("localhost:1")
        ));
        for foreign in [
            "http://evil.example",
            "http://127.0.0.1:8081",
            "https://127.0.0.1:8080",
            "http://127.0.0.1:8080.evil.example",
            "null",
            "",
        ] {
            assert!(!origin_allowed(Some(foreign), host), "{foreign}");
        }
        assert!(!origin_allowed(Some("http://127.0.0.1:8080"), None));
    }

    #[test]
    fn a_session_thread_that_fails_or_panics_is_reported_to_the_page() {
        let (events, mut rx) = broadcast::channel(8);
        let stop = AtomicBool::new(false);
        let ending = guarded(&events, &stop, || panic!("capacity overflow"));
        let reason = ending.expect("a panic is a failure");
        assert!(reason.contains("capacity overflow"), "{reason}");
        let page = rx.try_recv().unwrap();
        assert!(
            page.as_str().contains(r#""type":"error""#),
            "{}",
            page.as_str()
        );
        assert!(
            page.as_str().contains("capacity overflow"),
            "{}",
            page.as_str()
        );

        let ending = guarded(&events, &stop, || Err(Error::State("disk gone".into())));
        assert_eq!(ending.as_deref(), Some("disk gone"));
        assert!(rx.try_recv().unwrap().as_str().contains("disk gone"));
        // Returning on its own while nobody asked it to stop is a failure too.
        assert!(guarded(&events, &stop, || Ok(())).is_some());
        assert!(rx.try_recv().is_ok());
        // Told to stop: nothing to report.
        stop.store(true, Ordering::SeqCst);
        assert_eq!(guarded(&events, &stop, || Ok(())), None);
        assert!(rx.try_recv().is_err());
    }

    #[test]
    fn the_server_config_is_checked_whole() {
        assert!(ServerConfig::default().validate().is_ok());
        for epochs in [0, MAX_EPOCHS + 1, 10_000] {
            let cfg = ServerConfig {
                train_epochs: epochs,
                ..Default::default()
            };
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains("train_epochs") && e.contains("500"), "{e}");
        }
        for speed in [0.0, -1.0, 101.0, f64::NAN, f64::INFINITY] {
            let cfg = ServerConfig {
                speed,
                ..Default::default()
            };
            assert!(cfg.validate().unwrap_err().to_string().contains("speed"));
        }
        let cfg = ServerConfig {
            session: SessionConfig {
                window: usize::MAX,
                ..Default::default()
            },
            ..Default::default()
        };
        assert!(cfg.validate().unwrap_err().to_string().contains("window"));
    }

    #[test]
    fn tokens_compare_whole() {
        assert!(token_matches(Some("ab12"), "ab12"));
        assert!(!token_matches(Some("ab1"), "ab12"));
        assert!(!token_matches(Some("ab13"), "ab12"));
        assert!(!token_matches(None, "ab12"));
    }
}
