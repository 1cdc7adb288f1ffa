//! Command line of `formation-ros2`.

use crate::node::ZenohOptions;
use crate::robots::PoseSource;
use std::path::PathBuf;

/// Speaks ROS 2 over Zenoh in rmw_zenoh's wire format (`RMW_IMPLEMENTATION=rmw_zenoh_cpp` on
/// the ROS side): `robots` lets real robots replace the plant, `expose` shows the simulated
/// fleet to ROS 2 tools. Runs until the scenario's last step, SIGINT or SIGTERM.
#[derive(Debug, clap::Parser)]
#[command(name = "formation-ros2", version)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub mode: Mode,
}

/// The two directions.
#[derive(Debug, clap::Subcommand)]
pub enum Mode {
    /// Real robots replace the plant: publishes each agent's command as
    /// geometry_msgs/msg/Twist on /<ns_i>/cmd_vel and takes robot i's pose from /<ns_i>/odom
    /// (nav_msgs/msg/Odometry) or a geometry_msgs/msg/Pose2D topic. Start it instead of
    /// formation-plant; the agents are unchanged.
    Robots(RobotsArgs),
    /// The simulated plant's robots seen from ROS 2: publishes every robot's odometry on
    /// /<ns_i>/odom and, for the robots given to --control, enters the fleet as their
    /// controller, taking their commands from /<ns_i>/cmd_vel.
    Expose(ExposeArgs),
}

/// What both modes share.
#[derive(Debug, clap::Args)]
pub struct Common {
    /// Scenario file (TOML): the same file the fleet runs.
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,

    /// Fleet run name [default: the scenario's name].
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,

    /// iceoryx2 resource prefix [env: FORMATION_PREFIX, default: formation_].
    #[arg(long, value_name = "PREFIX")]
    pub prefix: Option<String>,

    /// ROS namespaces of robots 1..n, comma separated [default: robot1,robot2,…].
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub namespaces: Vec<String>,

    /// ROS_DOMAIN_ID [default: $ROS_DOMAIN_ID, else 0].
    #[arg(long, value_name = "D")]
    pub domain_id: Option<u32>,

    /// Command topic, relative to each namespace.
    #[arg(long, value_name = "TOPIC", default_value = "cmd_vel")]
    pub cmd_topic: String,

    /// Zenoh endpoint to connect to, e.g. the rmw_zenohd router tcp/HOST:7447 (repeatable)
    /// [default without --connect and --listen: tcp/localhost:7447, as rmw_zenoh's nodes].
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,

    /// Zenoh endpoint to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,

    /// Zenoh configuration file (JSON5) to start from, e.g. the one ZENOH_SESSION_CONFIG_URI
    /// gives the robots; --connect and --listen override its endpoints.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,

    /// Writes what the run measured to FILE (JSON) at the end.
    #[arg(long, value_name = "FILE")]
    pub stats_json: Option<PathBuf>,
}

impl Common {
    /// The Zenoh options.
    pub fn zenoh(&self) -> ZenohOptions {
        ZenohOptions {
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            config: self.zenoh_config.clone(),
        }
    }
}

/// `formation-ros2 robots`.
#[derive(Debug, clap::Args)]
pub struct RobotsArgs {
    /// Scenario, fleet, namespaces, Zenoh.
    #[command(flatten)]
    pub common: Common,

    /// The robots' pose message: odom (nav_msgs/msg/Odometry) or pose2d
    /// (geometry_msgs/msg/Pose2D).
    #[arg(long, value_enum, default_value = "odom")]
    pub pose: PoseSource,

    /// Pose topic, relative to each namespace [default: odom for odom, pose2d for pose2d].
    #[arg(long, value_name = "TOPIC")]
    pub pose_topic: Option<String>,

    /// Tick rate in Hz [default: 1/h of the scenario].
    #[arg(long, value_name = "R")]
    pub rate_hz: Option<f64>,

    /// Consecutive deadline misses after which a robot is stopped.
    #[arg(long, value_name = "M", default_value_t = 10)]
    pub stop_after_misses: u32,

    /// Seconds to wait for the agents and the robots' first poses.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub connect_timeout: f64,

    /// Seconds without a pose after which a robot is sent v = ω = 0 until it reports again.
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    pub pose_timeout: f64,

    /// Start time only once a recorder (formation-monitor record) is attached.
    #[arg(long)]
    pub wait_recorder: bool,
}

/// `formation-ros2 expose`.
#[derive(Debug, clap::Args)]
pub struct ExposeArgs {
    /// Scenario, fleet, namespaces, Zenoh.
    #[command(flatten)]
    pub common: Common,

    /// Odometry topic, relative to each namespace.
    #[arg(long, value_name = "TOPIC", default_value = "odom")]
    pub odom_topic: String,

    /// Robots (1-based ids, comma separated) whose controller is on the ROS side: this process
    /// enters the fleet as their agents and sends the plant their newest cmd_vel.
    #[arg(long, value_name = "IDS", value_delimiter = ',')]
    pub control: Vec<usize>,

    /// Seconds without a cmd_vel after which a ROS-controlled robot gets no command (the
    /// plant holds, then stops it, as for any silent controller).
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    pub cmd_timeout: f64,

    /// Seconds to wait for the plant's first poses.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub start_timeout: f64,
}
