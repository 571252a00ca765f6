//! `appj monitor --all` over Zenoh: two jets, each with its plant node and controller node (one
//! with a standby), seen by one fleet view with a line per jet.

use crate::support::{
    linked_sessions, npv_controller, spawn_plant, start_controller, wait_for_token,
};
use appj::node::controller::{ControllerCore, ControllerSettings, Reference};
use appj::node::fleet::run_fleet_monitor;
use appj::node::plant::PlantSettings;
use appj_msgs::JetId;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fleet_view_has_a_line_per_jet_with_its_active_controller() {
    let (plant_side, controller_side) = linked_sessions().await;
    let period = Duration::from_millis(100);
    let mut stops = Vec::new();
    let mut plants = Vec::new();
    let mut controllers = Vec::new();
    for (name, standby) in [("fleet-a", true), ("fleet-b", false)] {
        let jet = JetId::new(name).unwrap();
        let core = |ticket| {
            let settings = ControllerSettings {
                jet: jet.clone(),
                period,
                max_age: Duration::from_secs(1),
                reference: Reference::Constant(38.0),
                ticket,
                ..ControllerSettings::default()
            };
            ControllerCore::new(settings, npv_controller())
        };
        let first = appj::node::election::new_ticket();
        let (stop, task) = start_controller(&controller_side, core(first));
        stops.push(stop);
        controllers.push((first, task));
        if standby {
            let second = appj_msgs::ControllerTicket {
                started_ms: first.started_ms + 1,
                id: first.id.wrapping_add(1),
            };
            let (stop, task) = start_controller(&controller_side, core(second));
            stops.push(stop);
            controllers.push((second, task));
        }
        wait_for_token(&plant_side, &jet, "controller", Duration::from_secs(10)).await;
        let (plant, stop) = spawn_plant(
            &plant_side,
            PlantSettings {
                jet,
                period,
                ..PlantSettings::default()
            },
        );
        plants.push(plant);
        stops.push(stop);
    }
    let mut out = Vec::new();
    let view = tokio::time::timeout(
        Duration::from_secs(30),
        run_fleet_monitor(
            &plant_side,
            Duration::from_millis(300),
            Some(10),
            false,
            &mut out,
            std::future::pending(),
        ),
    )
    .await
    .expect("ten refreshes")
    .unwrap();
    let text = String::from_utf8(out).unwrap();
    let last = text.trim_end().rsplit("\n\n").next().unwrap();
    println!("{last}");
    assert_eq!(view.jets().len(), 2, "{last}");
    for (name, controllers_alive) in [("fleet-a", 2), ("fleet-b", 1)] {
        let j = &view.jets()[name];
        assert!(j.plant_alive, "{name}: {last}");
        assert_eq!(
            j.controllers.tickets().count(),
            controllers_alive,
            "{name}: {last}"
        );
        assert!(j.ts_c.is_some() && j.status.is_some(), "{name}: {last}");
        let line = last.lines().find(|l| l.starts_with(name)).unwrap();
        let active = j.controllers.active().unwrap();
        assert!(line.contains(&format!("{:08x}", active.id)), "{line}");
    }
    // The older ticket of fleet-a is the active one.
    assert_eq!(
        view.jets()["fleet-a"].controllers.active(),
        Some(controllers[0].0)
    );
    assert_eq!(view.malformed, 0);
    for stop in stops {
        let _ = stop.send(());
    }
    for p in plants {
        p.await.unwrap().unwrap();
    }
    for (_, c) in controllers {
        c.await.unwrap().unwrap();
    }
    plant_side.close().await.unwrap();
    controller_side.close().await.unwrap();
}
