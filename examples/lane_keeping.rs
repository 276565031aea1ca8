//! Lane keeping on the bundled winding track under gusts and a road crown.
//!
//! `cargo run --release --example lane_keeping -- [out.png]`
//!
//! Drives three `lane_keeping` routes with the expert (green), then the
//! same first route with the expert's steering held back by a slow human
//! response (purple): its infractions are marked with blue circles. Prints
//! per-route distance, mean and largest lateral offset from the lane centre,
//! and infractions, then writes a map view.

use uail::drive::benchmark::{cases, Suite};
use uail::drive::env::Disturbance;
use uail::drive::render::{MapView, MarkerKind};
use uail::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig, HumanResponse, Town};
use uail::env::{Environment, Event};
use uail::expert::Expert;

fn main() -> uail::Result<()> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "lane_keeping.png".into());
    let town = Town::bundled("track")?;
    let routes = cases(&town, Suite::LaneKeeping)?;
    let mut env = DriveEnv::new(DriveConfig {
        town: "track".into(),
        npcs: 0,
        disturbance: Disturbance::lane_keeping(),
        ..Default::default()
    })?;
    let mut view = MapView::new(&town).title("track: lane keeping under gusts and crown");
    let slow = ExpertConfig {
        human: Some(HumanResponse {
            lag_s: 1.2,
            ..Default::default()
        }),
        ..Default::default()
    };
    for k in 0..4 {
        let (case, cfg) = if k == 3 {
            (&routes[0], slow)
        } else {
            (&routes[k], ExpertConfig::default())
        };
        let mut expert = DriveExpert::new(cfg)?;
        env.set_case(Some(case.route))?;
        env.reset(k as u64)?;
        expert.reset(k as u64);
        let mut points = vec![env.ego().pos];
        view.add_marker(env.ego().pos, MarkerKind::Start);
        let (mut infractions, mut success) = (0, false);
        let (mut sum, mut worst, mut frames) = (0.0f64, 0.0f64, 0u32);
        loop {
            let action = expert.act(&env)?;
            let step = env.step(&action)?;
            points.push(env.ego().pos);
            let lateral = env.scene().lateral.abs();
            sum += lateral;
            worst = worst.max(lateral);
            frames += 1;
            for e in &step.events {
                match e {
                    Event::Infraction(_) => {
                        infractions += 1;
                        view.add_marker(env.ego().pos, MarkerKind::Infraction);
                    }
                    Event::GoalReached => success = true,
                    Event::Progress { .. } => {}
                }
            }
            if step.done() {
                break;
            }
        }
        view.add_marker(env.route().goal_pos, MarkerKind::Goal);
        let color = if k == 3 { [150, 0, 170] } else { [0, 150, 60] };
        view.add_trajectory(points, color);
        println!(
            "route {k}: {:.0} m, success {success}, lateral offset mean {:.2} m max {:.2} m, infractions {infractions}{}",
            env.odometer(),
            sum / f64::from(frames.max(1)),
            worst,
            if k == 3 { " (slow human response)" } else { "" }
        );
    }
    view.save_png(&out)?;
    println!("wrote {out}");
    Ok(())
}
