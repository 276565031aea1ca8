//! Drives the expert through a town and writes a map-view PNG.
//!
//! `cargo run --release --example drive_town -- [town1|town2] [out.png]`
//!
//! Five navigation routes are driven by the default expert (green lines),
//! one by an expert with heavy steering noise (purple line) whose
//! infractions are marked with blue circles.

use uail::drive::benchmark::{cases, Suite};
use uail::drive::render::{MapView, MarkerKind};
use uail::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig, HumanResponse, Town};
use uail::env::{Environment, Event};
use uail::expert::Expert;

fn main() -> uail::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let town_name = args.get(1).map_or("town1", String::as_str);
    let out = args
        .get(2)
        .cloned()
        .unwrap_or_else(|| format!("{town_name}.png"));
    let town = Town::bundled(town_name)?;
    let routes = cases(&town, Suite::Navigation)?;
    let mut env = DriveEnv::new(DriveConfig {
        town: town_name.into(),
        npcs: 20,
        ..Default::default()
    })?;
    let mut view = MapView::new(&town).title(format!("{town_name}: expert routes"));
    let noisy = ExpertConfig {
        human: Some(HumanResponse {
            steer_noise: 0.6,
            ..Default::default()
        }),
        ..Default::default()
    };
    for (k, case) in routes.iter().take(6).enumerate() {
        let cfg = if k == 5 {
            noisy
        } else {
            ExpertConfig::default()
        };
        let mut expert = DriveExpert::new(cfg)?;
        env.set_case(Some(case.route))?;
        env.reset(k as u64)?;
        expert.reset(k as u64);
        let mut points = vec![env.ego().pos];
        view.add_marker(env.ego().pos, MarkerKind::Start);
        let mut infractions = 0;
        let mut success = false;
        loop {
            let action = expert.act(&env)?;
            let step = env.step(&action)?;
            points.push(env.ego().pos);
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
        let color = if k == 5 { [150, 0, 170] } else { [0, 150, 60] };
        view.add_trajectory(points, color);
        println!(
            "route {k} ({}): {:.0} m, success {success}, infractions {infractions}{}",
            case.label,
            env.odometer(),
            if k == 5 { " (noisy expert)" } else { "" }
        );
    }
    view.save_png(&out)?;
    println!("wrote {out}");
    Ok(())
}
