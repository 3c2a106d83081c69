//! The HTTPS side: the page, `/ws` (control and status), `/video` (JPEG frames) and `/lock`.
//!
//! Every request needs the token (from the URL's `token`, or the cookie the page's first load
//! sets); 5 bad tokens per minute from one address and that address gets 429. The WebSockets
//! also need `Origin` = this page's origin. `/ws` takes the control lock: a second page gets
//! 409 unless it asks `takeover=1`, and the page it replaces is told and closed.

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use axum::body::Bytes;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{ConnectInfo, RawQuery, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use futures_util::{SinkExt, StreamExt};
use operator_app::auth::{self, base64, cookie_value, inline_blocks, origin_ok, query_value};
use operator_app::control::Input;
use operator_app::limits::FailureLimiter;
use operator_app::lock::{ControlLock, SessionId};
use operator_app::protocol::{to_text, FleetView, Role, ServerMsg, MAX_MESSAGE_BYTES};
use operator_app::session::{Handled, PageSession, SessionConfig};
use tokio::sync::{oneshot, watch};

/// The page, embedded in the binary (one file: HTML, CSS and JS; no CDN).
const PAGE: &str = include_str!("../../../web/index.html");

/// Most WebSockets open at once (control and video together).
const MAX_SOCKETS: usize = 8;

/// What the web side tells the DDS thread.
#[derive(Debug)]
pub enum Event {
    /// The control lock changed hands.
    Controller(Option<SessionId>),
    /// Page input that passed its session's filters.
    Input(Input),
}

/// A camera image as it came from DDS.
#[derive(Debug)]
pub struct Image {
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `rgb8`, `bgr8`, `rgba8`, `bgra8` or `mono8`.
    pub encoding: String,
    /// Bytes per row.
    pub step: u32,
    /// The pixels.
    pub data: Vec<u8>,
}

struct SharedInner {
    fleet: watch::Sender<FleetView>,
    grant: watch::Sender<u64>,
    image: watch::Sender<Option<Arc<Image>>>,
}

/// What the DDS thread shares with the web side (latest values).
#[derive(Clone)]
pub struct Shared(Arc<SharedInner>);

impl Shared {
    /// Empty values.
    pub fn new() -> Self {
        Self(Arc::new(SharedInner {
            fleet: watch::Sender::new(FleetView::default()),
            grant: watch::Sender::new(0),
            image: watch::Sender::new(None),
        }))
    }

    /// The fleet as last set.
    pub fn fleet(&self) -> FleetView {
        self.0.fleet.borrow().clone()
    }

    /// A new fleet view (pages are told if it changed).
    pub fn set_fleet(&self, view: FleetView) {
        self.0.fleet.send_if_modified(|v| {
            let changed = *v != view;
            *v = view;
            changed
        });
    }

    /// The granted robot's finger opening (pages are told of changes over 2 mm).
    pub fn set_gripper_opening(&self, opening_m: f64) {
        self.0.fleet.send_if_modified(|v| {
            let changed = v
                .gripper_opening_m
                .is_none_or(|o| (o - opening_m).abs() > 0.002);
            if changed {
                v.gripper_opening_m = Some(opening_m);
            }
            changed
        });
    }

    /// The granted robot changed.
    pub fn grant_changed(&self) {
        self.0.grant.send_modify(|g| *g += 1);
        self.0.fleet.send_modify(|v| v.gripper_opening_m = None);
    }

    /// The granted robot's newest camera image (`None`: no camera).
    pub fn set_image(&self, image: Option<Arc<Image>>) {
        self.0.image.send_replace(image);
    }
}

/// The web side's settings.
#[derive(Debug, Clone)]
pub struct WebConfig {
    /// Per-connection filters and the mapping.
    pub session: SessionConfig,
    /// Told to the page.
    pub send_rate_hz: f64,
    /// Status messages per second (and on change).
    pub status_rate_hz: f64,
    /// Most video frames per second.
    pub video_rate_hz: f64,
    /// JPEG quality.
    pub jpeg_quality: u8,
    /// Camera name (`none`: no video).
    pub camera: String,
}

/// What [`start`] needs.
pub struct Start {
    /// Where to listen.
    pub bind: SocketAddr,
    /// The access token.
    pub token: String,
    /// TLS.
    pub tls: Arc<rustls::ServerConfig>,
    /// Settings.
    pub config: WebConfig,
    /// To the DDS thread.
    pub events: mpsc::Sender<Event>,
    /// From the DDS thread.
    pub shared: Shared,
    /// The node's time origin (input ages are measured against it).
    pub epoch: Instant,
}

/// The running server.
pub struct Server {
    /// The port it listens on.
    pub port: u16,
    handle: axum_server::Handle,
    runtime: tokio::runtime::Runtime,
}

impl Server {
    /// Stops serving (open sockets are dropped).
    pub fn stop(self) {
        self.handle.shutdown();
        self.runtime.shutdown_timeout(Duration::from_secs(1));
    }
}

struct App {
    token: String,
    config: WebConfig,
    events: Mutex<mpsc::Sender<Event>>,
    shared: Shared,
    epoch: Instant,
    csp: HeaderValue,
    lock: Mutex<ControlLock>,
    kicks: Mutex<HashMap<SessionId, oneshot::Sender<()>>>,
    next_id: AtomicU64,
    sockets: AtomicUsize,
    viewers: AtomicUsize,
    failures: Mutex<FailureLimiter<IpAddr>>,
    jpeg: watch::Sender<Option<Bytes>>,
}

fn locked<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl App {
    fn now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    fn send(&self, ev: Event) -> bool {
        locked(&self.events).send(ev).is_ok()
    }

    /// The token check; `Ok(true)` when it came in the URL (the page then sets the cookie).
    fn authorize(
        &self,
        headers: &HeaderMap,
        query: Option<&str>,
        peer: IpAddr,
    ) -> Result<bool, Response> {
        let now = self.now_s();
        let mut failures = locked(&self.failures);
        if failures.blocked(&peer, now) {
            return Err((StatusCode::TOO_MANY_REQUESTS, "too many bad tokens\n").into_response());
        }
        let from_query = query.and_then(|q| query_value(q, "token"));
        let from_cookie = headers
            .get_all(header::COOKIE)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .find_map(|c| cookie_value(c, auth::COOKIE));
        let ok = |t: Option<&str>| {
            t.is_some_and(|t| auth::token_eq(t.as_bytes(), self.token.as_bytes()))
        };
        if ok(from_query) {
            Ok(true)
        } else if ok(from_cookie) {
            Ok(false)
        } else {
            failures.fail(peer, now);
            // The address, never the token.
            log::warn!("refused a request from {peer}: no valid token");
            Err((
                StatusCode::UNAUTHORIZED,
                "a valid token is needed: open the URL the node printed\n",
            )
                .into_response())
        }
    }

    /// The WebSocket checks common to `/ws` and `/video`.
    fn check_socket(
        &self,
        headers: &HeaderMap,
        query: Option<&str>,
        peer: IpAddr,
    ) -> Result<(), Response> {
        self.authorize(headers, query, peer)?;
        let h = |n: header::HeaderName| headers.get(n).and_then(|v| v.to_str().ok());
        if !origin_ok(h(header::ORIGIN), h(header::HOST)) {
            log::warn!(
                "refused a WebSocket from {peer}: Origin {:?} is not this page's",
                h(header::ORIGIN)
            );
            return Err((StatusCode::FORBIDDEN, "wrong Origin\n").into_response());
        }
        if self.sockets.load(Ordering::SeqCst) >= MAX_SOCKETS {
            return Err((StatusCode::SERVICE_UNAVAILABLE, "too many pages\n").into_response());
        }
        Ok(())
    }
}

/// Counts an open socket while alive.
struct Counted<'a>(&'a AtomicUsize);

impl<'a> Counted<'a> {
    fn new(c: &'a AtomicUsize) -> Self {
        c.fetch_add(1, Ordering::SeqCst);
        Self(c)
    }
}

impl Drop for Counted<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

fn csp() -> String {
    let hashes = |tag: &str| {
        inline_blocks(PAGE, tag)
            .into_iter()
            .map(|b| {
                let d = ring::digest::digest(&ring::digest::SHA256, b.as_bytes());
                format!("'sha256-{}'", base64(d.as_ref()))
            })
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "default-src 'none'; script-src {}; style-src {}; connect-src 'self'; img-src 'self' data: blob:; base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
        hashes("script"),
        hashes("style")
    )
}

/// Starts the server on its own tokio runtime (2 workers).
pub fn start(s: Start) -> Result<Server> {
    let listener =
        std::net::TcpListener::bind(s.bind).with_context(|| format!("listening on {}", s.bind))?;
    listener.set_nonblocking(true)?;
    let port = listener.local_addr()?.port();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("operator_app web")
        .enable_io()
        .enable_time()
        .build()
        .context("the tokio runtime")?;
    let app = Arc::new(App {
        token: s.token,
        config: s.config,
        events: Mutex::new(s.events),
        shared: s.shared,
        epoch: s.epoch,
        csp: HeaderValue::from_str(&csp())?,
        lock: Mutex::new(ControlLock::default()),
        kicks: Mutex::new(HashMap::new()),
        next_id: AtomicU64::new(1),
        sockets: AtomicUsize::new(0),
        viewers: AtomicUsize::new(0),
        failures: Mutex::new(FailureLimiter::new(5, 60.0)),
        jpeg: watch::Sender::new(None),
    });
    let router = Router::new()
        .route("/", get(page))
        .route("/lock", get(lock_state))
        .route("/ws", get(control_ws))
        .route("/video", get(video_ws))
        .with_state(Arc::clone(&app));
    let handle = axum_server::Handle::new();
    let tls = axum_server::tls_rustls::RustlsConfig::from_config(s.tls);
    let h = handle.clone();
    runtime.spawn(async move {
        let served = axum_server::from_tcp_rustls(listener, tls)
            .handle(h)
            .serve(router.into_make_service_with_connect_info::<SocketAddr>())
            .await;
        if let Err(e) = served {
            log::error!("the HTTPS server stopped: {e}");
        }
    });
    if app.config.camera != "none" {
        runtime.spawn(encoder(Arc::clone(&app)));
    }
    Ok(Server {
        port,
        handle,
        runtime,
    })
}

fn secure_headers(app: &App, r: &mut Response) {
    let h = r.headers_mut();
    h.insert(header::CONTENT_SECURITY_POLICY, app.csp.clone());
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
}

async fn page(
    State(app): State<Arc<App>>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
) -> Response {
    let from_query = match app.authorize(&headers, query.as_deref(), peer.ip()) {
        Ok(q) => q,
        Err(r) => return r,
    };
    let mut r = ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], PAGE).into_response();
    secure_headers(&app, &mut r);
    if from_query {
        let cookie = format!(
            "{}={}; Path=/; Secure; HttpOnly; SameSite=Strict",
            auth::COOKIE,
            app.token
        );
        if let Ok(v) = HeaderValue::from_str(&cookie) {
            r.headers_mut().insert(header::SET_COOKIE, v);
        }
    }
    r
}

/// 200 when the controls are free, 409 when another page holds them (the page asks after its
/// `/ws` failed, to offer "Take over").
async fn lock_state(
    State(app): State<Arc<App>>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
) -> Response {
    if let Err(r) = app.authorize(&headers, query.as_deref(), peer.ip()) {
        return r;
    }
    if locked(&app.lock).holder().is_some() {
        (StatusCode::CONFLICT, "another page has the controls\n").into_response()
    } else {
        (StatusCode::OK, "free\n").into_response()
    }
}

async fn control_ws(
    State(app): State<Arc<App>>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
    upgrade: WebSocketUpgrade,
) -> Response {
    if let Err(r) = app.check_socket(&headers, query.as_deref(), peer.ip()) {
        return r;
    }
    let take_over = query
        .as_deref()
        .and_then(|q| query_value(q, "takeover"))
        .is_some();
    let id = app.next_id.fetch_add(1, Ordering::SeqCst);
    let acquired = locked(&app.lock).acquire(id, take_over);
    match acquired {
        Err(_) => {
            log::info!("refused a second page from {peer}: another page has the controls");
            return (StatusCode::CONFLICT, "another page has the controls\n").into_response();
        }
        Ok(Some(old)) => {
            log::info!("page {id} from {peer} took over from page {old}");
            if let Some(k) = locked(&app.kicks).remove(&old) {
                let _ = k.send(());
            }
        }
        Ok(None) => log::info!("page {id} from {peer} connected"),
    }
    let (kick_tx, kick_rx) = oneshot::channel();
    locked(&app.kicks).insert(id, kick_tx);
    let failed = Arc::clone(&app);
    upgrade
        .max_message_size(MAX_MESSAGE_BYTES)
        .max_frame_size(MAX_MESSAGE_BYTES)
        .on_failed_upgrade(move |_| {
            locked(&failed.lock).release(id);
            locked(&failed.kicks).remove(&id);
        })
        .on_upgrade(move |socket| control_socket(app, id, socket, kick_rx))
}

fn text(m: &ServerMsg) -> Message {
    Message::Text(to_text(m).into())
}

async fn control_socket(
    app: Arc<App>,
    id: SessionId,
    socket: WebSocket,
    mut kick: oneshot::Receiver<()>,
) {
    let _count = Counted::new(&app.sockets);
    app.send(Event::Controller(Some(id)));
    let (mut tx, mut rx) = socket.split();
    let mut session = PageSession::new(id, app.config.session);
    let c = &app.config;
    let hello = ServerMsg::Hello {
        send_rate_hz: c.send_rate_hz,
        max_linear_speed_m_per_s: c.session.mapping.max_linear_speed_m_per_s,
        max_angular_speed_rad_per_s: c.session.mapping.max_angular_speed_rad_per_s,
        precision_scale: c.session.mapping.precision_scale,
        tilt_full_deg: c.session.mapping.tilt_full_deg,
        camera: c.camera.clone(),
    };
    let mut fleet = app.shared.0.fleet.subscribe();
    let mut grant = app.shared.0.grant.subscribe();
    let status = |session: &PageSession,
                  fleet: &watch::Receiver<FleetView>,
                  grant: &watch::Receiver<u64>| {
        text(&ServerMsg::Status {
            fleet: fleet.borrow().clone(),
            you: Role::Control,
            grant: *grant.borrow(),
            rtt_ms: session.clock().last_rtt_s().map(|r| r * 1000.0),
        })
    };
    let mut ping = tokio::time::interval(Duration::from_millis(250));
    ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut beat = tokio::time::interval(Duration::from_secs_f64(1.0 / c.status_rate_hz));
    beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let first = [text(&hello), status(&session, &fleet, &grant)];
    for m in first {
        if tx.send(m).await.is_err() {
            return close(&app, id);
        }
    }
    loop {
        let out = tokio::select! {
            m = rx.next() => match m {
                Some(Ok(Message::Text(t))) => {
                    if let Handled::Input(i) | Handled::Clock(i) = session.handle(app.now_s(), t.as_str()) {
                        if !app.send(Event::Input(i)) {
                            break;
                        }
                    }
                    None
                }
                Some(Ok(Message::Binary(_) | Message::Ping(_) | Message::Pong(_))) => None,
                Some(Ok(Message::Close(_)) | Err(_)) | None => break,
            },
            _ = ping.tick() => Some(text(&session.ping(app.now_s()))),
            _ = beat.tick() => Some(status(&session, &fleet, &grant)),
            r = fleet.changed() => { if r.is_err() { break; } Some(status(&session, &fleet, &grant)) }
            r = grant.changed() => { if r.is_err() { break; } Some(status(&session, &fleet, &grant)) }
            _ = &mut kick => {
                let _ = tx.send(text(&ServerMsg::Kicked)).await;
                let _ = tx
                    .send(Message::Close(Some(CloseFrame { code: 4001, reason: "taken over".into() })))
                    .await;
                break;
            }
        };
        if let Some(m) = out {
            if tx.send(m).await.is_err() {
                break;
            }
        }
    }
    let d = session.drops();
    log::info!(
        "page {id} closed (dropped: {} stale, {} before the clock was known, {} over the rate, {} malformed)",
        d.stale,
        d.no_offset,
        d.rate,
        d.malformed
    );
    close(&app, id);
}

fn close(app: &App, id: SessionId) {
    app.send(Event::Input(Input::Closed { session: id }));
    locked(&app.lock).release(id);
    locked(&app.kicks).remove(&id);
}

async fn video_ws(
    State(app): State<Arc<App>>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
    upgrade: WebSocketUpgrade,
) -> Response {
    if let Err(r) = app.check_socket(&headers, query.as_deref(), peer.ip()) {
        return r;
    }
    upgrade
        .max_message_size(MAX_MESSAGE_BYTES)
        .on_upgrade(move |socket| video_socket(app, socket))
}

/// Frames to one page: the newest only, and the next only after the page says it drew the last
/// (a text message), or after 2 s.
async fn video_socket(app: Arc<App>, socket: WebSocket) {
    let _count = Counted::new(&app.sockets);
    let _viewer = Counted::new(&app.viewers);
    let (mut tx, mut rx) = socket.split();
    let mut frames = app.jpeg.subscribe();
    frames.mark_changed();
    let mut in_flight: Option<tokio::time::Instant> = None;
    loop {
        let deadline =
            in_flight.unwrap_or_else(|| tokio::time::Instant::now() + Duration::from_secs(3600));
        tokio::select! {
            r = frames.changed(), if in_flight.is_none() => {
                if r.is_err() { break; }
                let f = frames.borrow_and_update().clone().unwrap_or_default();
                if tx.send(Message::Binary(f)).await.is_err() { break; }
                in_flight = Some(tokio::time::Instant::now() + Duration::from_secs(2));
            }
            m = rx.next() => match m {
                Some(Ok(Message::Text(_))) => in_flight = None,
                Some(Ok(Message::Close(_)) | Err(_)) | None => break,
                Some(Ok(_)) => {}
            },
            _ = tokio::time::sleep_until(deadline), if in_flight.is_some() => in_flight = None,
        }
    }
}

/// Encodes the newest camera image as JPEG, at most `video_rate_hz`, while a page watches.
async fn encoder(app: Arc<App>) {
    let mut images = app.shared.0.image.subscribe();
    let period = Duration::from_secs_f64(1.0 / app.config.video_rate_hz);
    let mut next = tokio::time::Instant::now();
    let mut warned = false;
    loop {
        if images.changed().await.is_err() {
            break;
        }
        if app.viewers.load(Ordering::SeqCst) == 0 {
            continue;
        }
        tokio::time::sleep_until(next).await;
        next = tokio::time::Instant::now() + period;
        let img = images.borrow_and_update().clone();
        let Some(img) = img else {
            app.jpeg.send_replace(None);
            continue;
        };
        let q = app.config.jpeg_quality;
        match tokio::task::spawn_blocking(move || jpeg(&img, q)).await {
            Ok(Ok(b)) => {
                app.jpeg.send_replace(Some(Bytes::from(b)));
            }
            Ok(Err(e)) if !warned => {
                log::warn!("camera image: {e}");
                warned = true;
            }
            _ => {}
        }
    }
}

/// One image as JPEG.
fn jpeg(img: &Image, quality: u8) -> Result<Vec<u8>> {
    use jpeg_encoder::{ColorType, Encoder};
    let (color, channels) = match img.encoding.as_str() {
        "rgb8" => (ColorType::Rgb, 3),
        "bgr8" => (ColorType::Bgr, 3),
        "rgba8" => (ColorType::Rgba, 4),
        "bgra8" => (ColorType::Bgra, 4),
        "mono8" => (ColorType::Luma, 1),
        e => anyhow::bail!("encoding {e:?} is not one of rgb8, bgr8, rgba8, bgra8, mono8"),
    };
    let (w, h) = (img.width as usize, img.height as usize);
    let row = w * channels;
    let step = (img.step as usize).max(row);
    anyhow::ensure!(
        w > 0 && h > 0 && w <= 65535 && h <= 65535 && img.data.len() >= step * (h - 1) + row,
        "{}x{} image with step {} has {} bytes",
        w,
        h,
        img.step,
        img.data.len()
    );
    let packed: Vec<u8> = if step == row {
        img.data[..row * h].to_vec()
    } else {
        (0..h)
            .flat_map(|y| &img.data[y * step..y * step + row])
            .copied()
            .collect()
    };
    let mut out = Vec::new();
    Encoder::new(&mut out, quality).encode(&packed, w as u16, h as u16, color)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_encode_with_any_step() {
        let img = Image {
            width: 4,
            height: 2,
            encoding: "rgb8".into(),
            step: 16,
            data: vec![200; 32],
        };
        let j = jpeg(&img, 80).unwrap();
        assert_eq!(&j[..2], &[0xff, 0xd8]);
        let bad = Image {
            encoding: "yuv422".into(),
            ..img
        };
        assert!(jpeg(&bad, 80).is_err());
    }

    #[test]
    fn the_page_is_one_self_contained_file_under_its_csp() {
        let c = csp();
        assert!(c.contains("script-src 'sha256-"), "{c}");
        assert!(c.contains("style-src 'sha256-"), "{c}");
        assert!(
            !PAGE.contains("http://") && !PAGE.contains("https://"),
            "no CDN"
        );
        assert!(
            !PAGE.contains(" style=\""),
            "inline style attributes would be blocked"
        );
        assert!(
            !PAGE.contains(" onclick="),
            "inline handlers would be blocked"
        );
    }
}
