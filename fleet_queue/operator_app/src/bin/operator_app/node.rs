//! `operator_app`: the operator's phone page (issue 14), one per operator, in `/`.
//!
//! Serves an HTTPS page and two WebSockets from the same origin (`/ws` for control and status,
//! `/video` for the camera, JPEG, latest frame only) and turns the page's input into what the
//! scripted operator publishes: `/operator/delta_twist_cmds` (geometry_msgs/TwistStamped),
//! `/operator/gripper` (std_msgs/Float64MultiArray `[+1 close | −1 open]`) and
//! `/operator/segment_done` (std_msgs/Empty), all with `hitl_ros::qos::command()`. It watches
//! `/fleet/status` (latched) and, for the granted robot only, `/<robot>/camera/<camera>/image_raw`
//! and `/<robot>/joint_states` (subscribed at the grant, dropped at the release, so the sim
//! renders only that camera).
//!
//! Threads: this one owns the DDS node and the safety state machine
//! ([`operator_app::control::Control`]): it publishes, polls the subscriptions and runs the
//! watchdog; a tokio runtime (2 workers) serves HTTP/WS and hands page input over a channel.
//! Shutdown is the project's `ctrlc` handler (no `tokio::signal`: rustdds goes deaf after an
//! EINTR on its threads, tests/README.md). Run with `--help` for the parameters.

use std::net::SocketAddr;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use hitl_ros::config::NodeSpec;
use hitl_ros::isolation::Isolation;
use hitl_ros::node::{create_node, RosNode};
use hitl_ros::params::{ParamDecl, Params};
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    geometry_msgs::msg as geometry_msgs, sensor_msgs::msg as sensor_msgs, std_msgs::msg as std_msgs,
};
use hitl_tamp_msgs::{msg, RosMessage};
use operator_app::control::{Control, Output};
use operator_app::mapping::{MappingConfig, Twist};
use operator_app::protocol::{FleetView, RobotView};
use operator_app::session::SessionConfig;
use ros2_client::{MessageTypeName, Publisher, Subscription};

use crate::tls;
use crate::web::{self, Event, Image, Shared, WebConfig};

fn spec() -> NodeSpec {
    let decls = vec![
        ParamDecl::string("bind_address", "0.0.0.0")
            .read_only()
            .describe("address the HTTPS server listens on (tests use 127.0.0.1)"),
        ParamDecl::integer("port", 8443)
            .range_i64(0, 65535)
            .read_only()
            .describe("HTTPS + WSS port, one origin (0: any free port, printed at start-up)"),
        ParamDecl::string("token", "")
            .read_only()
            .describe("access token in the page URL; empty: 128 random bits per start (never logged)"),
        ParamDecl::string("tls_cert_file", "")
            .read_only()
            .describe("PEM certificate chain; empty: a self-signed certificate made with rcgen, kept in state_dir"),
        ParamDecl::string("tls_key_file", "")
            .read_only()
            .describe("PEM private key of tls_cert_file"),
        ParamDecl::string_array("tls_san", &[])
            .read_only()
            .describe("extra DNS names / IP addresses of the self-signed certificate (default: localhost, 127.0.0.1, the hostname and the primary IPv4 address)"),
        ParamDecl::string("url_host", "")
            .read_only()
            .describe("host name or address in the printed URL; empty: bind_address if specific, else the primary IPv4 address"),
        ParamDecl::string("state_dir", "")
            .read_only()
            .describe("where the self-signed certificate is kept so a phone's exception survives restarts; empty: $XDG_STATE_HOME or ~/.local/state, /operator_app; 'none': a new one each start"),
        ParamDecl::double("max_linear_speed_m_per_s", 0.25)
            .units("m/s")
            .range_f64(0.001, 2.0)
            .read_only()
            .describe("TCP speed at full pad deflection (the gate clamps too)"),
        ParamDecl::double("max_angular_speed_rad_per_s", 1.0)
            .units("rad/s")
            .range_f64(0.001, 10.0)
            .read_only()
            .describe("TCP angular speed at full deflection"),
        ParamDecl::double("precision_scale", 0.25)
            .range_f64(0.01, 1.0)
            .read_only()
            .describe("speed scale of the page's fine toggle (contact steps)"),
        ParamDecl::double("tilt_full_deg", 30.0)
            .units("deg")
            .range_f64(5.0, 90.0)
            .read_only()
            .describe("tilt from the pose at deadman-down that gives full angular speed (tilt mode)"),
        ParamDecl::double("pad_dead_zone", 0.05)
            .range_f64(0.0, 0.5)
            .read_only()
            .describe("pad deflections below this fraction of full count as zero"),
        ParamDecl::string("frame_id", "panda_link0")
            .read_only()
            .describe("frame_id of the twists (the robot base frame)"),
        ParamDecl::double("send_rate_hz", 50.0)
            .units("Hz")
            .range_f64(10.0, 100.0)
            .read_only()
            .describe("how often the page sends its input while the deadman is held (told to the page)"),
        ParamDecl::double("max_input_rate_hz", 100.0)
            .units("Hz")
            .range_f64(10.0, 1000.0)
            .read_only()
            .describe("page input above this rate is dropped"),
        ParamDecl::double("max_input_age_s", 0.1)
            .units("s")
            .range_f64(0.005, 5.0)
            .read_only()
            .describe("page input older than this (offset-corrected page clock) is dropped"),
        ParamDecl::double("watchdog_timeout_s", 0.1)
            .units("s")
            .range_f64(0.02, 5.0)
            .read_only()
            .describe("moving but no fresh input for this long: one zero twist"),
        ParamDecl::string("camera", "wrist")
            .one_of(&["front", "wrist", "none"])
            .read_only()
            .describe("which camera of the granted robot the page shows"),
        ParamDecl::double("video_rate_hz", 20.0)
            .units("Hz")
            .range_f64(1.0, 60.0)
            .read_only()
            .describe("most frames per second sent to the page (latest frame only, one in flight)"),
        ParamDecl::integer("jpeg_quality", 80)
            .range_i64(10, 100)
            .read_only()
            .describe("JPEG quality of the camera stream"),
        ParamDecl::double("status_rate_hz", 5.0)
            .units("Hz")
            .range_f64(0.5, 50.0)
            .read_only()
            .describe("how often the page gets the fleet status (and on every change)"),
        ParamDecl::bool("print_qr", true)
            .read_only()
            .describe("print the page's URL as a QR code on stdout at start-up"),
    ];
    NodeSpec::new(
        "operator_app",
        "The operator's phone page: an HTTPS page whose touch pads, tilt and keys drive the fleet's active robot through /operator/*.",
    )
    .usage("operator_app [--ros-args ...]")
    .params(decls)
}

/// The node's settings, read from its parameters.
struct Settings {
    bind: SocketAddr,
    token: String,
    cert_file: String,
    key_file: String,
    sans: Vec<String>,
    state_dir: String,
    frame_id: String,
    watchdog_timeout_s: f64,
    camera: String,
    print_qr: bool,
    url_host: String,
    web: WebConfig,
}

fn settings(p: &Params) -> Result<Settings> {
    let ip: std::net::IpAddr = p
        .str("bind_address")?
        .parse()
        .context("bind_address is not an IP address")?;
    let port = u16::try_from(p.i64("port")?)?;
    let token = match p.str("token")? {
        "" => {
            let mut b = [0u8; 16];
            getrandom::fill(&mut b).map_err(|e| anyhow::anyhow!("random token: {e}"))?;
            operator_app::auth::hex(&b)
        }
        t if t.len() < 4 || !t.bytes().all(|c| c.is_ascii_alphanumeric()) => {
            bail!("token must be at least 4 ASCII letters or digits")
        }
        t => t.to_string(),
    };
    let mapping = MappingConfig {
        max_linear_speed_m_per_s: p.f64("max_linear_speed_m_per_s")?,
        max_angular_speed_rad_per_s: p.f64("max_angular_speed_rad_per_s")?,
        precision_scale: p.f64("precision_scale")?,
        tilt_full_deg: p.f64("tilt_full_deg")?,
        dead_zone: p.f64("pad_dead_zone")?,
    };
    let camera = p.str("camera")?.to_string();
    Ok(Settings {
        bind: SocketAddr::new(ip, port),
        token,
        cert_file: p.str("tls_cert_file")?.to_string(),
        key_file: p.str("tls_key_file")?.to_string(),
        sans: p.str_array("tls_san")?.to_vec(),
        state_dir: p.str("state_dir")?.to_string(),
        frame_id: p.str("frame_id")?.to_string(),
        watchdog_timeout_s: p.f64("watchdog_timeout_s")?,
        print_qr: p.bool("print_qr")?,
        url_host: p.str("url_host")?.to_string(),
        web: WebConfig {
            session: SessionConfig {
                max_input_age_s: p.f64("max_input_age_s")?,
                max_input_rate_hz: p.f64("max_input_rate_hz")?,
                mapping,
                ..SessionConfig::default()
            },
            send_rate_hz: p.f64("send_rate_hz")?,
            status_rate_hz: p.f64("status_rate_hz")?,
            video_rate_hz: p.f64("video_rate_hz")?,
            jpeg_quality: u8::try_from(p.i64("jpeg_quality")?)?,
            camera: camera.clone(),
        },
        camera,
    })
}

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

/// std_msgs/Empty as rmw puts it on the wire: one byte, `structure_needs_at_least_one_member`.
/// ros2-interfaces-jazzy-serde's `Empty` serializes to nothing, which Cyclone DDS (and so
/// rmw_cyclonedds / Fast DDS readers) refuse to deserialize; Rust readers of that `Empty`
/// ignore the byte (rustdds drops trailing bytes).
#[derive(serde::Serialize, Debug, Default)]
struct WireEmpty {
    structure_needs_at_least_one_member: u8,
}

struct Outputs {
    twist: Publisher<geometry_msgs::TwistStamped>,
    gripper: Publisher<std_msgs::Float64MultiArray>,
    done: Publisher<WireEmpty>,
}

impl Outputs {
    fn publish(&self, node: &RosNode, frame_id: &str, out: Output) {
        let r = match out {
            Output::Twist(t) => self
                .twist
                .publish(twist_msg(node, frame_id, &t))
                .map_err(|e| format!("{e:?}")),
            Output::Gripper(v) => self
                .gripper
                .publish(std_msgs::Float64MultiArray {
                    data: vec![v],
                    ..Default::default()
                })
                .map_err(|e| format!("{e:?}")),
            Output::Done => {
                log::info!("segment done");
                self.done
                    .publish(WireEmpty::default())
                    .map_err(|e| format!("{e:?}"))
            }
        };
        if let Err(e) = r {
            log::warn!("publish: {e}");
        }
    }
}

fn twist_msg(node: &RosNode, frame_id: &str, t: &Twist) -> geometry_msgs::TwistStamped {
    let v = |a: [f64; 3]| geometry_msgs::Vector3 {
        x: a[0],
        y: a[1],
        z: a[2],
    };
    geometry_msgs::TwistStamped {
        header: std_msgs::Header {
            stamp: node.stamp_now(),
            frame_id: frame_id.to_string(),
        },
        twist: geometry_msgs::Twist {
            linear: v(t.linear),
            angular: v(t.angular),
        },
    }
}

/// The granted robot's camera and joint states (subscribed while it is granted).
struct RobotIo {
    robot: String,
    image: Option<Subscription<sensor_msgs::Image>>,
    joints: Subscription<sensor_msgs::JointState>,
}

impl RobotIo {
    fn open(node: &mut RosNode, robot: &str, camera: &str) -> Result<Self> {
        let sensor = qos::sensor();
        let image = if camera == "none" {
            None
        } else {
            Some(node.create_subscription(
                &format!("/{robot}/camera/{camera}/image_raw"),
                ty("sensor_msgs", "Image"),
                &qos::camera_reader(),
            )?)
        };
        Ok(Self {
            robot: robot.to_string(),
            image,
            joints: node.create_subscription(
                &format!("/{robot}/joint_states"),
                ty("sensor_msgs", "JointState"),
                &sensor,
            )?,
        })
    }
}

fn phase_name(phase: u8) -> &'static str {
    match phase {
        msg::RobotStatus::IDLE => "idle",
        msg::RobotStatus::PLANNING => "planning",
        msg::RobotStatus::TAMP => "tamp",
        msg::RobotStatus::WAITING_FOR_OPERATOR => "waiting",
        msg::RobotStatus::HUMAN => "human",
        msg::RobotStatus::POLICY => "policy",
        msg::RobotStatus::LOST => "lost",
        _ => "?",
    }
}

fn fleet_view(st: &msg::FleetStatus) -> FleetView {
    FleetView {
        heard: true,
        active_robot: st.active_robot.clone(),
        queue: st.queue.clone(),
        needed_action: st
            .robots
            .iter()
            .find(|r| r.robot == st.active_robot)
            .map(|r| r.needed_action.clone())
            .unwrap_or_default(),
        robots: st
            .robots
            .iter()
            .map(|r| RobotView {
                robot: r.robot.clone(),
                phase: phase_name(r.phase).to_string(),
                needed_action: r.needed_action.clone(),
            })
            .collect(),
        gripper_opening_m: None,
    }
}

fn run() -> Result<ExitCode> {
    let Some(config) = hitl_ros::node::start(&spec())? else {
        return Ok(ExitCode::SUCCESS);
    };
    let s = settings(config.params())?;
    let tls = tls::load_or_make(&s.cert_file, &s.key_file, &s.sans, &s.state_dir)?;

    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;

    let mut node = create_node(&config, Isolation::FromEnv)?;
    let status: Subscription<msg::FleetStatus> = node.create_subscription(
        "/fleet/status",
        msg::FleetStatus::message_type_name(),
        &qos::latched(),
    )?;
    let command = qos::command();
    let out = Outputs {
        twist: node.create_publisher(
            "/operator/delta_twist_cmds",
            ty("geometry_msgs", "TwistStamped"),
            &command,
        )?,
        gripper: node.create_publisher(
            "/operator/gripper",
            ty("std_msgs", "Float64MultiArray"),
            &command,
        )?,
        done: node.create_publisher("/operator/segment_done", ty("std_msgs", "Empty"), &command)?,
    };

    // The web side.
    let epoch = Instant::now();
    let (events_tx, events) = mpsc::channel::<Event>();
    let shared = Shared::new();
    let server = web::start(web::Start {
        bind: s.bind,
        token: s.token.clone(),
        tls: tls.server_config.clone(),
        config: s.web.clone(),
        events: events_tx,
        shared: shared.clone(),
        epoch,
    })?;
    let url_host = if s.url_host.is_empty() {
        tls::url_host(s.bind, &tls.names)
    } else {
        s.url_host.clone()
    };
    let url = format!("https://{url_host}:{}/?token={}", server.port, s.token);
    // The URL goes to stdout for the person who started the node, never to the log.
    println!("operator_app: open {url}");
    if s.print_qr {
        if let Ok(code) = qrcode::QrCode::new(url.as_bytes()) {
            let text = code
                .render::<qrcode::render::unicode::Dense1x2>()
                .quiet_zone(true)
                .build();
            println!("{text}");
        }
    }
    println!("operator_app: certificate SHA-256 {}", tls.fingerprint);
    log::info!(
        "{} up: https on {}:{} (certificate {}; names {:?})",
        config.fully_qualified_name(),
        s.bind.ip(),
        server.port,
        tls.origin,
        tls.names
    );

    let mut control = Control::new(s.watchdog_timeout_s);
    let mut robot: Option<RobotIo> = None;
    let now_s = || epoch.elapsed().as_secs_f64();
    while !stop.load(Ordering::SeqCst) {
        // Page input: publish as it comes (the wait is the loop's pace).
        match events.recv_timeout(Duration::from_millis(2)) {
            Ok(ev) => {
                let o = match ev {
                    Event::Controller(id) => {
                        log::info!("page {id:?} has the controls");
                        control.set_controller(id)
                    }
                    Event::Input(i) => control.input(i, now_s()),
                };
                if let Some(o) = o {
                    out.publish(&node, &s.frame_id, o);
                }
                // Drain what else is there before polling DDS.
                continue_draining(&events, &mut control, &out, &node, &s.frame_id, now_s);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => bail!("the web server stopped"),
        }
        if let Some(o) = control.tick(now_s()) {
            log::info!("watchdog: no fresh input; stopped");
            out.publish(&node, &s.frame_id, o);
        }
        // The grant.
        let mut newest = None;
        while let Ok(Some((m, _))) = status.take() {
            newest = Some(m);
        }
        if let Some(st) = newest {
            let mut view = fleet_view(&st);
            let active = (!st.active_robot.is_empty()
                && hitl_ros::names::validate_namespace(&format!("/{}", st.active_robot)).is_ok())
            .then_some(st.active_robot.as_str());
            if control.grant() != active {
                if let Some(o) = control.set_grant(active) {
                    out.publish(&node, &s.frame_id, o);
                }
                log::info!("granted: {}", active.unwrap_or("nobody"));
                robot = match active {
                    Some(r) => Some(RobotIo::open(&mut node, r, &s.camera)?),
                    None => None,
                };
                shared.grant_changed();
                shared.set_image(None);
            }
            view.gripper_opening_m = shared
                .fleet()
                .gripper_opening_m
                .filter(|_| robot.as_ref().is_some_and(|r| r.robot == view.active_robot));
            shared.set_fleet(view);
        }
        // The granted robot's camera and gripper.
        if let Some(io) = &robot {
            let mut frame = None;
            if let Some(sub) = &io.image {
                while let Ok(Some((m, _))) = sub.take() {
                    frame = Some(m);
                }
            }
            if let Some(m) = frame {
                shared.set_image(Some(Arc::new(Image {
                    width: m.width,
                    height: m.height,
                    encoding: m.encoding,
                    step: m.step,
                    data: m.data,
                })));
            }
            let mut opening = None;
            while let Ok(Some((m, _))) = io.joints.take() {
                let o: f64 = m
                    .name
                    .iter()
                    .zip(&m.position)
                    .filter(|(n, _)| n.contains("finger_joint"))
                    .map(|(_, q)| *q)
                    .sum();
                if o.is_finite() {
                    opening = Some(o);
                }
            }
            if let Some(o) = opening {
                shared.set_gripper_opening(o);
            }
        }
    }
    if let Some(o) = control.shutdown() {
        out.publish(&node, &s.frame_id, o);
    }
    log::info!("{} stopping", config.fully_qualified_name());
    server.stop();
    Ok(ExitCode::SUCCESS)
}

/// Handles every event already queued (a burst is published without waiting on DDS polls).
fn continue_draining(
    events: &mpsc::Receiver<Event>,
    control: &mut Control,
    out: &Outputs,
    node: &RosNode,
    frame_id: &str,
    now_s: impl Fn() -> f64,
) {
    while let Ok(ev) = events.try_recv() {
        let o = match ev {
            Event::Controller(id) => {
                log::info!("page {id:?} has the controls");
                control.set_controller(id)
            }
            Event::Input(i) => control.input(i, now_s()),
        };
        if let Some(o) = o {
            out.publish(node, frame_id, o);
        }
    }
}

/// The node's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("operator_app: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_ros::config::{self, Startup};

    #[test]
    fn help_lists_the_parameters_with_units() {
        let Startup::Help(text) =
            config::init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("--help gives help")
        };
        for name in [
            "bind_address",
            "port",
            "token",
            "max_linear_speed_m_per_s",
            "max_input_age_s",
            "watchdog_timeout_s",
            "camera",
        ] {
            assert!(text.contains(name), "{name} missing from:\n{text}");
        }
    }

    #[test]
    fn parameters_reach_the_settings() {
        let Startup::Run(c) = config::init_from(
            &spec(),
            [
                "--ros-args",
                "-p",
                "token:=t0k3n",
                "-p",
                "max_input_age_s:=0.2",
                "-p",
                "bind_address:=127.0.0.1",
            ],
            None,
            |_| unreachable!(),
        )
        .unwrap() else {
            panic!()
        };
        let s = settings(c.params()).unwrap();
        assert_eq!(s.token, "t0k3n");
        assert_eq!(s.web.session.max_input_age_s, 0.2);
        assert_eq!(s.bind.to_string(), "127.0.0.1:8443");
        assert_eq!(s.web.session.mapping.max_linear_speed_m_per_s, 0.25);
        // An empty token is 128 random bits.
        let Startup::Run(c) =
            config::init_from(&spec(), ["--ros-args"], None, |_| unreachable!()).unwrap()
        else {
            panic!()
        };
        assert_eq!(settings(c.params()).unwrap().token.len(), 32);
    }
}
