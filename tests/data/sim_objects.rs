//! Points on single objects (docs/simulator.md#points-on-real-objects), from scenes built
//! directly through the library.

use bevtrack::sim::actors::{Body, CarStyle, Pose};
use bevtrack::sim::probe::scan_single_actor;

const STILL: Pose = Pose {
    phase: 0.0,
    swing: 0.0,
};

fn car() -> Body {
    Body::Car {
        style: CarStyle::Sedan,
        paint: 0.3,
    }
}

#[test]
fn side_view_car_at_20m() {
    let r = scan_single_actor(
        car(),
        [3.9, 1.6, 1.56],
        STILL,
        20.0,
        0.0,
        std::f64::consts::FRAC_PI_2,
        1,
    );
    println!("side 20 m: {} points", r.points_in_box);
    assert!(
        (350..=600).contains(&r.points_in_box),
        "{}",
        r.points_in_box
    );
    assert_eq!(
        r.visible_rays, r.unoccluded_rays,
        "nothing occludes a lone car"
    );
}

#[test]
fn rear_view_car_at_35m() {
    let r = scan_single_actor(car(), [3.9, 1.6, 1.56], STILL, 35.0, 0.0, 0.0, 2);
    println!("rear 35 m: {} points", r.points_in_box);
    assert!((40..=110).contains(&r.points_in_box), "{}", r.points_in_box);
}

#[test]
fn pedestrian_at_9m() {
    let ped = Body::Pedestrian {
        cloth: 0.3,
        skin: 0.3,
    };
    let walking = Pose {
        phase: 1.0,
        swing: 1.0,
    };
    let r = scan_single_actor(ped, [0.82, 0.68, 1.74], walking, 8.9, 0.0, 1.2, 3);
    println!("pedestrian 9 m: {} points", r.points_in_box);
    assert!(
        (250..=600).contains(&r.points_in_box),
        "{}",
        r.points_in_box
    );
}

#[test]
fn points_fall_with_distance() {
    let counts: Vec<usize> = [10.0, 20.0, 40.0]
        .iter()
        .map(|d| scan_single_actor(car(), [3.9, 1.6, 1.56], STILL, *d, 0.0, 1.0, 4).points_in_box)
        .collect();
    println!("{counts:?}");
    assert!(
        counts[0] > 2 * counts[1] && counts[1] > 2 * counts[2],
        "{counts:?}"
    );
}
