//! `formation-ros2`: see `formation-ros2 --help`.

use clap::Parser;
use formation::app::{self, AppError};
use formation_ros2::cli::{Cli, Common, Mode};
use formation_ros2::node::check_endpoints;

fn main() {
    // Zenoh reports every session and link at `info`; this process says what matters itself.
    app::init_logging_with_default("info,zenoh=warn");
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        tracing::error!("{e:#}");
        let code = e.downcast_ref::<AppError>().map_or(1, AppError::exit_code);
        std::process::exit(code);
    }
}

fn domain(flag: Option<u32>) -> Result<u32, AppError> {
    if let Some(d) = flag {
        return Ok(d);
    }
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(v) if !v.trim().is_empty() => v.trim().parse().map_err(|_| {
            AppError::BadInput(format!(
                "ROS_DOMAIN_ID={v:?}: expected a non-negative integer"
            ))
        }),
        _ => Ok(0),
    }
}

/// The namespaces of robots 1..=n, checked.
fn namespaces(common: &Common, n: usize) -> Result<Vec<String>, AppError> {
    let list: Vec<String> = if common.namespaces.is_empty() {
        (1..=n).map(|i| format!("robot{i}")).collect()
    } else {
        common.namespaces.clone()
    };
    if list.len() != n {
        return Err(AppError::BadInput(format!(
            "--namespaces: {} given for {n} robots (one per robot, in id order)",
            list.len()
        )));
    }
    for ns in &list {
        formation_ros2::rmw::check_name("--namespaces", ns)
            .map_err(|e| AppError::BadInput(e.to_string()))?;
    }
    Ok(list)
}

fn check_common(common: &Common) -> Result<(), AppError> {
    check_endpoints("--connect", &common.connect)?;
    check_endpoints("--listen", &common.listen)?;
    formation_ros2::rmw::check_name("--cmd-topic", &common.cmd_topic)
        .map_err(|e| AppError::BadInput(e.to_string()))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.mode {
        Mode::Robots(a) => {
            check_common(&a.common)?;
            let connect_timeout = app::positive_seconds("--connect-timeout", a.connect_timeout)?;
            let pose_timeout = app::positive_seconds("--pose-timeout", a.pose_timeout)?;
            let pose_topic = a.pose_topic.clone().unwrap_or_else(|| {
                match a.pose {
                    formation_ros2::robots::PoseSource::Odom => "odom",
                    formation_ros2::robots::PoseSource::Pose2d => "pose2d",
                }
                .to_owned()
            });
            formation_ros2::rmw::check_name("--pose-topic", &pose_topic)
                .map_err(|e| AppError::BadInput(e.to_string()))?;
            let loaded = app::load(&a.common.scenario)?;
            let period = match a.rate_hz {
                None => app::positive_seconds("h of the scenario", loaded.model.h)?,
                Some(r) if r.is_finite() && r > 0.0 => app::positive_seconds("--rate-hz", 1.0 / r)?,
                Some(r) => {
                    return Err(AppError::BadInput(format!("--rate-hz {r}: must be > 0")).into())
                }
            };
            let spec =
                app::fleet_spec(&loaded, a.common.run.as_deref(), a.common.prefix.as_deref())?;
            let opts = formation_ros2::robots::RobotsOptions {
                namespaces: namespaces(&a.common, loaded.model.n())?,
                spec,
                pose: a.pose,
                pose_topic,
                cmd_topic: a.common.cmd_topic.clone(),
                domain: domain(a.common.domain_id)?,
                zenoh: a.common.zenoh(),
                period,
                stop_after_misses: a.stop_after_misses,
                connect_timeout,
                pose_timeout,
                wait_recorder: a.wait_recorder,
                stats_json: a.common.stats_json.clone(),
            };
            formation_ros2::robots::run(loaded, opts)
        }
        Mode::Expose(a) => {
            check_common(&a.common)?;
            formation_ros2::rmw::check_name("--odom-topic", &a.odom_topic)
                .map_err(|e| AppError::BadInput(e.to_string()))?;
            let cmd_timeout = app::positive_seconds("--cmd-timeout", a.cmd_timeout)?;
            let start_timeout = app::positive_seconds("--start-timeout", a.start_timeout)?;
            let loaded = app::load(&a.common.scenario)?;
            let n = loaded.model.n();
            let mut control = Vec::new();
            for &id in &a.control {
                if id == 0 || id > n {
                    return Err(AppError::BadInput(format!(
                        "--control {id}: no such robot; {} has robots 1..={n}",
                        loaded.scenario.origin()
                    ))
                    .into());
                }
                if control.contains(&(id - 1)) {
                    return Err(AppError::BadInput(format!("--control {id}: given twice")).into());
                }
                control.push(id - 1);
            }
            let spec =
                app::fleet_spec(&loaded, a.common.run.as_deref(), a.common.prefix.as_deref())?;
            let opts = formation_ros2::expose::ExposeOptions {
                namespaces: namespaces(&a.common, n)?,
                spec,
                odom_topic: a.odom_topic.clone(),
                cmd_topic: a.common.cmd_topic.clone(),
                domain: domain(a.common.domain_id)?,
                zenoh: a.common.zenoh(),
                control,
                cmd_timeout,
                start_timeout,
                stats_json: a.common.stats_json.clone(),
            };
            formation_ros2::expose::run(loaded, opts)
        }
    }
}
