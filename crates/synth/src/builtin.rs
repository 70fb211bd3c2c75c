//! The built-in objects (the synthetic benchmark suite lists exactly these).

use crate::spec::{Bore, ObjectSpec, Shape, StackPart, Transform, UnionPart};

fn rot(x: f64, y: f64, z: f64) -> Transform {
    Transform {
        rotate_deg: [x, y, z],
        ..Transform::default()
    }
}

fn at(t: [f64; 3]) -> Transform {
    Transform {
        translate: t,
        ..Transform::default()
    }
}

fn obj(name: &str, shape: Shape, transform: Transform) -> ObjectSpec {
    ObjectSpec {
        name: name.to_owned(),
        shape,
        transform,
    }
}

fn bx(x: f64, y: f64, z: f64) -> Shape {
    Shape::Box {
        size: [x, y, z],
        bore: None,
    }
}

fn cyl(radius: f64, height: f64) -> Shape {
    Shape::Cylinder {
        radius,
        height,
        bore: None,
    }
}

fn stacked(shape: Shape) -> StackPart {
    StackPart {
        shape,
        offset: [0.0, 0.0],
    }
}

/// The built-in objects, names unique. Those whose sharp curves are all straight lines
/// ([`crate::SynthObject::is_line_only`]) form the line-only subset.
pub fn builtin_objects() -> Vec<ObjectSpec> {
    let tilt = rot(18.0, -12.0, 27.0);
    vec![
        obj("box", bx(1.0, 0.7, 0.5), tilt),
        obj("cube", bx(1.0, 1.0, 1.0), rot(35.0, 0.0, 40.0)),
        obj("plate", bx(1.0, 0.75, 0.12), rot(10.0, 20.0, 15.0)),
        obj(
            "triangular-prism",
            Shape::Prism {
                sides: 3,
                radius: 0.5,
                height: 0.8,
                bore: None,
            },
            tilt,
        ),
        obj(
            "hex-prism",
            Shape::Prism {
                sides: 6,
                radius: 0.5,
                height: 0.6,
                bore: None,
            },
            rot(25.0, 10.0, 0.0),
        ),
        obj(
            "octagonal-prism",
            Shape::Prism {
                sides: 8,
                radius: 0.5,
                height: 0.4,
                bore: None,
            },
            rot(-20.0, 15.0, 10.0),
        ),
        obj(
            "l-bracket",
            Shape::Extrusion {
                polygon: vec![
                    [0.0, 0.0],
                    [1.0, 0.0],
                    [1.0, 0.3],
                    [0.3, 0.3],
                    [0.3, 0.9],
                    [0.0, 0.9],
                ],
                height: 0.45,
                bore: None,
            },
            tilt,
        ),
        obj(
            "t-beam",
            Shape::Extrusion {
                polygon: vec![
                    [-0.5, 0.3],
                    [-0.5, 0.5],
                    [0.5, 0.5],
                    [0.5, 0.3],
                    [0.1, 0.3],
                    [0.1, -0.5],
                    [-0.1, -0.5],
                    [-0.1, 0.3],
                ],
                height: 0.6,
                bore: None,
            },
            rot(30.0, -20.0, 10.0),
        ),
        obj(
            "star-prism",
            Shape::Extrusion {
                polygon: (0..10)
                    .map(|k| {
                        let a =
                            std::f64::consts::TAU * k as f64 / 10.0 + std::f64::consts::FRAC_PI_2;
                        let r = if k % 2 == 0 { 0.5 } else { 0.22 };
                        [r * a.cos(), r * a.sin()]
                    })
                    .collect(),
                height: 0.3,
                bore: None,
            },
            rot(35.0, 0.0, 12.0),
        ),
        obj(
            "pyramid",
            Shape::Cone {
                bottom_radius: 0.55,
                top_radius: 0.0,
                height: 0.7,
                sides: Some(4),
            },
            rot(8.0, 5.0, 20.0),
        ),
        obj(
            "pyramid-frustum",
            Shape::Cone {
                bottom_radius: 0.6,
                top_radius: 0.3,
                height: 0.5,
                sides: Some(5),
            },
            rot(15.0, -10.0, 5.0),
        ),
        obj(
            "chamfered-block",
            Shape::ChamferedBox {
                size: [1.0, 0.7, 0.5],
                chamfer: 0.12,
            },
            tilt,
        ),
        obj(
            "block-on-block",
            Shape::Stack {
                parts: vec![stacked(bx(1.0, 0.8, 0.35)), stacked(bx(0.5, 0.45, 0.4))],
            },
            rot(12.0, -8.0, 30.0),
        ),
        obj(
            "stepped-tower",
            Shape::Stack {
                parts: vec![
                    stacked(bx(1.0, 1.0, 0.25)),
                    StackPart {
                        shape: bx(0.7, 0.6, 0.25),
                        offset: [0.1, 0.05],
                    },
                    stacked(bx(0.35, 0.3, 0.3)),
                ],
            },
            rot(15.0, 10.0, -25.0),
        ),
        obj(
            "two-blocks",
            Shape::Union {
                parts: vec![
                    UnionPart {
                        shape: bx(0.5, 0.4, 0.6),
                        transform: Transform::default(),
                    },
                    UnionPart {
                        shape: bx(0.3, 0.3, 0.3),
                        transform: Transform {
                            translate: [0.65, 0.2, 0.1],
                            rotate_deg: [0.0, 0.0, 30.0],
                            scale: 1.0,
                        },
                    },
                ],
            },
            rot(10.0, 0.0, 20.0),
        ),
        obj("cylinder", cyl(0.35, 1.0), rot(40.0, 15.0, 0.0)),
        obj(
            "tube",
            Shape::Cylinder {
                radius: 0.5,
                height: 0.7,
                bore: Some(0.3),
            },
            rot(35.0, -10.0, 0.0),
        ),
        obj(
            "cone",
            Shape::Cone {
                bottom_radius: 0.5,
                top_radius: 0.0,
                height: 0.9,
                sides: None,
            },
            rot(20.0, 10.0, 0.0),
        ),
        obj(
            "frustum",
            Shape::Cone {
                bottom_radius: 0.5,
                top_radius: 0.25,
                height: 0.6,
                sides: None,
            },
            rot(-25.0, 10.0, 0.0),
        ),
        obj(
            "hex-nut",
            Shape::Prism {
                sides: 6,
                radius: 0.5,
                height: 0.35,
                bore: Some(0.25),
            },
            rot(40.0, 10.0, 15.0),
        ),
        obj(
            "box-with-bore",
            Shape::Box {
                size: [1.0, 0.8, 0.4],
                bore: Some(Bore {
                    radius: 0.2,
                    center: [0.15, 0.0],
                }),
            },
            rot(35.0, 5.0, 20.0),
        ),
        obj(
            "rounded-block",
            Shape::RoundedBox {
                size: [1.0, 0.7, 0.4],
                radius: 0.15,
            },
            rot(30.0, -15.0, 20.0),
        ),
        obj(
            "filleted-cylinder",
            Shape::FilletedCylinder {
                radius: 0.45,
                height: 0.6,
                fillet: 0.12,
            },
            rot(-30.0, 15.0, 0.0),
        ),
        obj(
            "cylinder-on-block",
            Shape::Stack {
                parts: vec![stacked(bx(1.0, 0.8, 0.3)), stacked(cyl(0.25, 0.5))],
            },
            rot(20.0, -10.0, 25.0),
        ),
        obj(
            "stepped-shaft",
            Shape::Stack {
                parts: vec![
                    stacked(cyl(0.5, 0.2)),
                    stacked(cyl(0.3, 0.4)),
                    stacked(cyl(0.15, 0.4)),
                ],
            },
            rot(60.0, 0.0, 15.0),
        ),
        obj(
            "block-and-cylinder",
            Shape::Union {
                parts: vec![
                    UnionPart {
                        shape: bx(0.5, 0.5, 0.5),
                        transform: Transform::default(),
                    },
                    UnionPart {
                        shape: cyl(0.2, 0.6),
                        transform: at([0.6, 0.1, -0.1]),
                    },
                ],
            },
            rot(15.0, 20.0, 10.0),
        ),
    ]
}
