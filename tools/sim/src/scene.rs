//! The procedural scene: a table, a bin, and a heap of textured objects,
//! with exact ray casting.

use crate::rng::SimRng;
use crate::texture::Texture;
use donkit_schemas::geom::{dot, mat3_mul_vec, Pose, Quat};

/// Object id of pixels that hit nothing.
pub const ID_NONE: u16 = 0;
/// Object id of the table.
pub const ID_TABLE: u16 = 1;
/// Object id of the bin (floor and walls).
pub const ID_BIN: u16 = 2;
/// First object id of the pickable objects.
pub const ID_FIRST_OBJECT: u16 = 10;

/// A primitive in its own frame, centred at the origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A box with half extents along x, y, z (metres).
    Cuboid {
        /// Half extents.
        half: [f64; 3],
    },
    /// A cylinder along z.
    Cylinder {
        /// Radius (metres).
        radius: f64,
        /// Half height (metres).
        half_height: f64,
    },
    /// A sphere (only in the novel-object family).
    Sphere {
        /// Radius (metres).
        radius: f64,
    },
}

/// Which objects a heap is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ObjectFamily {
    /// Boxes and cylinders with the four texture patterns of the fold scenes.
    #[default]
    Standard,
    /// Objects of shapes and textures the standard family never has:
    /// spheres, flat discs and long sticks, with ring and grid patterns
    /// (the method's novel-object scenes).
    Novel,
}

impl Shape {
    fn bounding_radius(&self) -> f64 {
        match *self {
            Self::Cuboid { half } => dot(half, half).sqrt(),
            Self::Cylinder { radius, half_height } => (radius * radius + half_height * half_height).sqrt(),
            Self::Sphere { radius } => radius,
        }
    }

    /// Ray (origin o, direction d, object frame) → (t, normal) of the first hit with t > eps.
    fn intersect(&self, o: [f64; 3], d: [f64; 3]) -> Option<(f64, [f64; 3])> {
        const EPS: f64 = 1e-9;
        match *self {
            Self::Cuboid { half } => {
                let (mut tn, mut tf) = (f64::NEG_INFINITY, f64::INFINITY);
                let mut axis = 0;
                let mut sign = 0.0;
                for i in 0..3 {
                    if d[i].abs() < 1e-300 {
                        if o[i].abs() > half[i] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / d[i];
                    let mut t1 = (-half[i] - o[i]) * inv;
                    let mut t2 = (half[i] - o[i]) * inv;
                    let mut s = -1.0;
                    if t1 > t2 {
                        std::mem::swap(&mut t1, &mut t2);
                        s = 1.0;
                    }
                    if t1 > tn {
                        tn = t1;
                        axis = i;
                        sign = s;
                    }
                    tf = tf.min(t2);
                }
                if tn > tf || tn <= EPS {
                    return None;
                }
                let mut n = [0.0; 3];
                n[axis] = sign;
                Some((tn, n))
            }
            Self::Cylinder { radius, half_height } => {
                let mut best: Option<(f64, [f64; 3])> = None;
                let a = d[0] * d[0] + d[1] * d[1];
                if a > 1e-300 {
                    let b = 2.0 * (o[0] * d[0] + o[1] * d[1]);
                    let c = o[0] * o[0] + o[1] * o[1] - radius * radius;
                    let disc = b * b - 4.0 * a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / (2.0 * a);
                        let z = o[2] + t * d[2];
                        if t > EPS && z.abs() <= half_height {
                            let p = [o[0] + t * d[0], o[1] + t * d[1]];
                            best = Some((t, [p[0] / radius, p[1] / radius, 0.0]));
                        }
                    }
                }
                if d[2].abs() > 1e-300 {
                    for (zc, nz) in [(half_height, 1.0), (-half_height, -1.0)] {
                        let t = (zc - o[2]) / d[2];
                        if t > EPS && best.is_none_or(|(bt, _)| t < bt) {
                            let (x, y) = (o[0] + t * d[0], o[1] + t * d[1]);
                            if x * x + y * y <= radius * radius && d[2] * nz < 0.0 {
                                best = Some((t, [0.0, 0.0, nz]));
                            }
                        }
                    }
                }
                best
            }
            Self::Sphere { radius } => {
                // |o + t d|² = r², the nearer root in front of the origin (the far
                // one from inside).
                let a = dot(d, d);
                let b = dot(o, d);
                let c = dot(o, o) - radius * radius;
                let disc = b * b - a * c;
                if disc < 0.0 || a < 1e-300 {
                    return None;
                }
                let (near, far) = ((-b - disc.sqrt()) / a, (-b + disc.sqrt()) / a);
                let t = if near > EPS { near } else { far };
                if t <= EPS {
                    return None;
                }
                let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
                Some((t, [p[0] / radius, p[1] / radius, p[2] / radius]))
            }
        }
    }
}

/// One solid of the scene.
#[derive(Debug, Clone)]
pub struct Solid {
    /// Object id written to the ground truth.
    pub id: u16,
    /// Geometry in the solid's frame.
    pub shape: Shape,
    /// Pose of the solid in the world.
    pub world_from_object: Pose,
    object_from_world: Pose,
    /// `object_from_world` as a rotation matrix and translation.
    r_ow: [[f64; 3]; 3],
    t_ow: [f64; 3],
    radius: f64,
    /// Surface texture, evaluated in the solid's frame.
    pub texture: Texture,
}

impl Solid {
    /// A solid at a pose.
    #[must_use]
    pub fn new(id: u16, shape: Shape, world_from_object: Pose, texture: Texture) -> Self {
        let object_from_world = world_from_object.inverse();
        Self {
            r_ow: object_from_world.rotation.to_matrix(),
            t_ow: object_from_world.translation,
            id,
            shape,
            world_from_object,
            object_from_world,
            radius: shape.bounding_radius(),
            texture,
        }
    }
}

/// A ray hit.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    /// Ray parameter (with a camera ray `d = R·[x, y, 1]` this is Z along the optical axis).
    pub t: f64,
    /// World point.
    pub point: [f64; 3],
    /// World normal (unit).
    pub normal: [f64; 3],
    /// Index of the solid hit.
    pub solid: usize,
}

/// Settings of a procedural scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// Number of pickable objects.
    pub objects: usize,
    /// Inner half size of the bin (x, y), metres.
    pub bin_half: [f64; 2],
    /// Height of the bin walls above the floor, metres.
    pub wall_height_m: f64,
    /// Height of the bin floor's top surface above the table, metres.
    pub floor_z_m: f64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self { objects: 9, bin_half: [0.3, 0.2], wall_height_m: 0.12, floor_z_m: 0.02 }
    }
}

/// A scene: solids and a light.
#[derive(Debug, Clone)]
pub struct Scene {
    /// All solids (table, bin parts, objects).
    pub solids: Vec<Solid>,
    /// Unit direction towards the light (world).
    pub light_dir: [f64; 3],
    /// Ambient fraction of the shading.
    pub ambient: f32,
    /// The settings it was made from.
    pub config: SceneConfig,
}

fn hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let c = v * s;
    let x = c * (1.0 - ((h6 % 2.0) - 1.0).abs());
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

fn random_texture(rng: &mut SimRng, saturated: bool) -> Texture {
    random_texture_of(rng, saturated, ObjectFamily::Standard)
}

fn random_texture_of(rng: &mut SimRng, saturated: bool, family: ObjectFamily) -> Texture {
    let h = rng.unit() as f32;
    let (s0, s1) = if saturated { (0.5, 0.9) } else { (0.05, 0.2) };
    Texture {
        base: [
            hsv(h, rng.range(s0, s1) as f32, rng.range(0.35, 0.6) as f32),
            hsv(h + rng.range(-0.08, 0.08) as f32, rng.range(s0, s1) as f32, rng.range(0.6, 0.95) as f32),
        ],
        accent: hsv(h + rng.range(0.3, 0.7) as f32, rng.range(0.3, 1.0) as f32, rng.range(0.1, 1.0) as f32),
        scale_m: rng.range(0.006, 0.02) as f32,
        pattern: match family {
            ObjectFamily::Standard => rng.below(4) as u8,
            ObjectFamily::Novel => 4 + rng.below(2) as u8,
        },
        seed: rng.next_u64() as u32,
    }
}

impl Scene {
    /// The table and the empty bin.
    #[must_use]
    pub fn empty(config: &SceneConfig, seed: u64) -> Self {
        let mut rng = SimRng::new(seed, "fixtures");
        let mut solids = Vec::new();
        let table_tex = Texture {
            base: [[0.45, 0.32, 0.2], [0.62, 0.47, 0.3]],
            accent: [0.3, 0.2, 0.12],
            scale_m: 0.03,
            pattern: 1,
            seed: rng.next_u64() as u32,
        };
        solids.push(Solid::new(
            ID_TABLE,
            Shape::Cuboid { half: [1.5, 1.5, 0.05] },
            Pose::new(Quat::IDENTITY, [0.0, 0.0, -0.05]),
            table_tex,
        ));
        let [bx, by] = config.bin_half;
        let fz = config.floor_z_m;
        let bin_tex = random_texture(&mut rng, false);
        solids.push(Solid::new(
            ID_BIN,
            Shape::Cuboid { half: [bx, by, fz / 2.0] },
            Pose::new(Quat::IDENTITY, [0.0, 0.0, fz / 2.0]),
            bin_tex,
        ));
        let (wt, wh) = (0.01, config.wall_height_m);
        let wz = fz + wh / 2.0;
        for (c, half) in [
            ([bx + wt, 0.0, wz], [wt, by + 2.0 * wt, wh / 2.0]),
            ([-bx - wt, 0.0, wz], [wt, by + 2.0 * wt, wh / 2.0]),
            ([0.0, by + wt, wz], [bx, wt, wh / 2.0]),
            ([0.0, -by - wt, wz], [bx, wt, wh / 2.0]),
        ] {
            solids.push(Solid::new(ID_BIN, Shape::Cuboid { half }, Pose::new(Quat::IDENTITY, c), bin_tex));
        }
        let l = [0.3, -0.4, 1.0];
        let n = dot(l, l).sqrt();
        Self { solids, light_dir: [l[0] / n, l[1] / n, l[2] / n], ambient: 0.45, config: config.clone() }
    }

    /// A heap of `config.objects` objects in the bin, laid out from `seed`:
    /// the objects' shapes and textures come from `objects_seed`, their
    /// placement from `layout_seed` (same objects, re-shuffled heap).
    #[must_use]
    pub fn heap(config: &SceneConfig, objects_seed: u64, layout_seed: u64) -> Self {
        Self::heap_of(config, ObjectFamily::Standard, objects_seed, layout_seed)
    }

    /// [`Scene::heap`] with objects of `family`.
    #[must_use]
    pub fn heap_of(config: &SceneConfig, family: ObjectFamily, objects_seed: u64, layout_seed: u64) -> Self {
        let mut scene = Self::empty(config, objects_seed);
        let mut shapes = SimRng::new(objects_seed, "shapes");
        let mut layout = SimRng::new(layout_seed, "layout");
        let [bx, by] = config.bin_half;
        // Footprints placed so far: (x, y, radius, top z).
        let mut placed: Vec<(f64, f64, f64, f64)> = Vec::new();
        for k in 0..config.objects {
            let tex = random_texture_of(&mut shapes, true, family);
            let shape = match family {
                ObjectFamily::Standard => {
                    if shapes.unit() < 0.35 {
                        Shape::Cylinder { radius: shapes.range(0.02, 0.045), half_height: shapes.range(0.02, 0.06) }
                    } else {
                        Shape::Cuboid {
                            half: [shapes.range(0.025, 0.07), shapes.range(0.02, 0.05), shapes.range(0.012, 0.035)],
                        }
                    }
                }
                ObjectFamily::Novel => {
                    let r = shapes.unit();
                    if r < 0.45 {
                        Shape::Sphere { radius: shapes.range(0.022, 0.045) }
                    } else if r < 0.75 {
                        // Flat discs, thinner than any standard cylinder.
                        Shape::Cylinder { radius: shapes.range(0.035, 0.06), half_height: shapes.range(0.005, 0.01) }
                    } else {
                        // Long sticks, longer and thinner than any standard box.
                        Shape::Cuboid {
                            half: [shapes.range(0.08, 0.11), shapes.range(0.01, 0.016), shapes.range(0.008, 0.012)],
                        }
                    }
                }
            };
            let cyl = matches!(shape, Shape::Cylinder { .. }) && family == ObjectFamily::Standard;
            // Orientation: yaw, and for cylinders lying or upright.
            let yaw = layout.range(0.0, std::f64::consts::TAU);
            let lying = cyl && layout.unit() < 0.5;
            let mut q = Quat::from_axis_angle([0.0, 0.0, 1.0], yaw);
            let (foot_r, half_z) = match shape {
                Shape::Cuboid { half } => ((half[0] * half[0] + half[1] * half[1]).sqrt(), half[2]),
                Shape::Sphere { radius } => (radius, radius),
                Shape::Cylinder { radius, half_height } => {
                    if lying {
                        q = q * Quat::from_axis_angle([1.0, 0.0, 0.0], std::f64::consts::FRAC_PI_2);
                        (half_height.max(radius), radius)
                    } else {
                        (radius, half_height)
                    }
                }
            };
            let margin = foot_r * 0.7;
            let x = layout.range(-bx + margin, bx - margin);
            let y = layout.range(-by + margin, by - margin);
            // Rest on the floor or on top of what is already under the footprint.
            let base = placed
                .iter()
                .filter(|(px, py, pr, _)| ((px - x).powi(2) + (py - y).powi(2)).sqrt() < (pr + foot_r) * 0.8)
                .map(|p| p.3)
                .fold(config.floor_z_m, f64::max);
            let stacked = base > config.floor_z_m;
            if stacked {
                // A small tilt for objects lying on others.
                let axis = [layout.range(-1.0, 1.0), layout.range(-1.0, 1.0), 0.0];
                q = Quat::from_axis_angle(axis, layout.range(0.05, 0.25)) * q;
            }
            let z = base + half_z;
            placed.push((x, y, foot_r, z + half_z));
            scene.solids.push(Solid::new(ID_FIRST_OBJECT + k as u16, shape, Pose::new(q.normalized(), [x, y, z]), tex));
        }
        scene
    }

    /// The first hit of a world ray `o + t·d`, t > 0.
    #[must_use]
    pub fn cast(&self, o: [f64; 3], d: [f64; 3]) -> Option<Hit> {
        let dd = dot(d, d);
        let mut best: Option<Hit> = None;
        for (i, s) in self.solids.iter().enumerate() {
            // Bounding-sphere rejection.
            let c = s.world_from_object.translation;
            let oc = [c[0] - o[0], c[1] - o[1], c[2] - o[2]];
            let tc = dot(oc, d) / dd;
            let dist2 = dot(oc, oc) - tc * tc * dd;
            if dist2 > s.radius * s.radius {
                continue;
            }
            if let Some(b) = &best {
                // Closest possible hit of this sphere is beyond the best hit.
                let half_chord = ((s.radius * s.radius - dist2).max(0.0) / dd).sqrt();
                if tc - half_chord > b.t {
                    continue;
                }
            }
            let ol = mat3_mul_vec(&s.r_ow, o);
            let ol = [ol[0] + s.t_ow[0], ol[1] + s.t_ow[1], ol[2] + s.t_ow[2]];
            let dl = mat3_mul_vec(&s.r_ow, d);
            if let Some((t, n)) = s.shape.intersect(ol, dl) {
                if best.as_ref().is_none_or(|b| t < b.t) {
                    let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
                    best = Some(Hit { t, point: p, normal: s.world_from_object.transform_vector(n), solid: i });
                }
            }
        }
        best
    }

    /// Shaded linear colour of a hit (view-independent: albedo × Lambert).
    #[must_use]
    pub fn shade(&self, hit: &Hit) -> [f32; 3] {
        let s = &self.solids[hit.solid];
        let local = s.object_from_world.transform_point(hit.point);
        let a = s.texture.albedo(local);
        let lam = dot(hit.normal, self.light_dir).max(0.0) as f32;
        let k = self.ambient + (1.0 - self.ambient) * lam;
        [a[0] * k, a[1] * k, a[2] * k]
    }

    /// The pickable objects.
    pub fn objects(&self) -> impl Iterator<Item = &Solid> {
        self.solids.iter().filter(|s| s.id >= ID_FIRST_OBJECT)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuboid_and_cylinder_hits() {
        let b = Shape::Cuboid { half: [1.0, 1.0, 1.0] };
        let (t, n) = b.intersect([0.0, 0.0, 5.0], [0.0, 0.0, -1.0]).unwrap();
        assert!((t - 4.0).abs() < 1e-12 && n.iter().zip([0.0, 0.0, 1.0]).all(|(a, b)| (a - b).abs() < 1e-12));
        assert!(b.intersect([3.0, 0.0, 5.0], [0.0, 0.0, -1.0]).is_none());
        let c = Shape::Cylinder { radius: 1.0, half_height: 1.0 };
        let (t, n) = c.intersect([5.0, 0.0, 0.0], [-1.0, 0.0, 0.0]).unwrap();
        assert!((t - 4.0).abs() < 1e-12 && (n[0] - 1.0).abs() < 1e-12);
        let (t, n) = c.intersect([0.5, 0.0, 3.0], [0.0, 0.0, -1.0]).unwrap();
        assert!((t - 2.0).abs() < 1e-12 && n.iter().zip([0.0, 0.0, 1.0]).all(|(a, b)| (a - b).abs() < 1e-12));
    }

    #[test]
    fn heap_objects_are_in_the_bin() {
        let cfg = SceneConfig::default();
        let s = Scene::heap(&cfg, 1, 2);
        assert_eq!(s.objects().count(), cfg.objects);
        for o in s.objects() {
            let t = o.world_from_object.translation;
            assert!(t[0].abs() < cfg.bin_half[0] && t[1].abs() < cfg.bin_half[1] && t[2] > cfg.floor_z_m);
        }
        // A different layout moves the objects but keeps the shapes.
        let s2 = Scene::heap(&cfg, 1, 3);
        let a: Vec<_> = s.objects().map(|o| o.shape).collect();
        let b: Vec<_> = s2.objects().map(|o| o.shape).collect();
        assert_eq!(a, b);
        assert_ne!(s.objects().next().unwrap().world_from_object, s2.objects().next().unwrap().world_from_object);
    }

    #[test]
    fn sphere_hits() {
        let s = Shape::Sphere { radius: 2.0 };
        let (t, n) = s.intersect([0.0, 0.0, 5.0], [0.0, 0.0, -1.0]).unwrap();
        assert!((t - 3.0).abs() < 1e-12 && (n[2] - 1.0).abs() < 1e-12);
        // Grazing misses, and from inside the first hit is the far side.
        assert!(s.intersect([2.1, 0.0, 5.0], [0.0, 0.0, -1.0]).is_none());
        let (t, _) = s.intersect([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]).unwrap();
        assert!((t - 2.0).abs() < 1e-12, "{t}");
        // A ray pointing away misses.
        assert!(s.intersect([0.0, 0.0, 5.0], [0.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn novel_objects_share_no_shape_or_pattern_with_the_standard_family() {
        let cfg = SceneConfig::default();
        let standard_like = |sh: &Shape| match *sh {
            Shape::Cuboid { half } => {
                (0.025..0.07).contains(&half[0]) && (0.02..0.05).contains(&half[1]) && (0.012..0.035).contains(&half[2])
            }
            Shape::Cylinder { radius, half_height } => {
                (0.02..0.045).contains(&radius) && (0.02..0.06).contains(&half_height)
            }
            Shape::Sphere { .. } => false,
        };
        let mut kinds = std::collections::HashSet::new();
        for seed in 0..20 {
            let std_heap = Scene::heap(&cfg, seed, seed);
            assert!(std_heap.objects().all(|o| standard_like(&o.shape) && o.texture.pattern < 4));
            let novel = Scene::heap_of(&cfg, ObjectFamily::Novel, seed, seed);
            assert_eq!(novel.objects().count(), cfg.objects);
            for o in novel.objects() {
                assert!(!standard_like(&o.shape), "{:?}", o.shape);
                assert!(o.texture.pattern >= 4);
                kinds.insert(std::mem::discriminant(&o.shape));
                let t = o.world_from_object.translation;
                assert!(t[0].abs() < cfg.bin_half[0] && t[1].abs() < cfg.bin_half[1] && t[2] > cfg.floor_z_m);
            }
        }
        assert_eq!(kinds.len(), 3, "spheres, discs and sticks all occur");
    }

    #[test]
    fn straight_down_ray_hits_the_top_surface() {
        let s = Scene::empty(&SceneConfig::default(), 0);
        let h = s.cast([0.0, 0.0, 1.0], [0.0, 0.0, -1.0]).unwrap();
        assert_eq!(s.solids[h.solid].id, ID_BIN);
        assert!((h.point[2] - 0.02).abs() < 1e-12);
        let h = s.cast([1.0, 1.0, 1.0], [0.0, 0.0, -1.0]).unwrap();
        assert_eq!(s.solids[h.solid].id, ID_TABLE);
    }
}
