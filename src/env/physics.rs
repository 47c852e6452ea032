//! The rapier2d world of one episode: terrain, hull, legs on motorised revolute joints, the contact
//! listener (game over), Gymnasium's leg flags and Box2D's island-sleep rule ("the lander is not awake").
//!
//! Gymnasium builds a fresh Box2D world on every reset so that an episode never depends on the
//! previous one; [`World::new`] does the same with a fresh set of rapier structures. Within an
//! episode nothing is allocated per step beyond what rapier keeps in its own reused buffers.

use core::sync::atomic::{AtomicBool, Ordering};

use rapier2d::prelude::*;

use super::terrain::{CHUNKS, Terrain};
use super::{
    FPS, LANDER_POLY, LEG_AWAY, LEG_DOWN, LEG_H, LEG_SPRING_TORQUE, LEG_W, SCALE, VIEWPORT_H,
    VIEWPORT_W,
};

/// Box2D's `b2_linearSleepTolerance` (m/s): slower bodies count as resting.
pub const LINEAR_SLEEP_TOLERANCE: f32 = 0.01;
/// Box2D's `b2_angularSleepTolerance`: 2 degrees per second.
pub const ANGULAR_SLEEP_TOLERANCE: f32 = 2.0 / 180.0 * core::f32::consts::PI;
/// Box2D's `b2_timeToSleep` (s): how long the whole lander must rest before it falls asleep.
pub const TIME_TO_SLEEP: f32 = 0.5;

/// Box2D's `b2_polygonRadius`: every Box2D polygon and edge carries this skin, so shapes touch
/// (and contacts begin) 2 × 0.01 apart. Rapier's contact skin reproduces it.
const POLYGON_SKIN: f32 = 0.01;

/// Solver substeps per 1/50 s step, and Gauss-Seidel sweeps per substep. Box2D runs 180
/// velocity and 60 position iterations in one step; rapier's substepping solver needs far
/// fewer, but one sweep per substep leaves a resting lander jittering above the sleep
/// tolerances (see the README for the measurements behind these values).
const SOLVER_SUBSTEPS: usize = 8;
const PGS_ITERATIONS: usize = 2;

/// Distance bound from the hull's centre of mass to any point of the lander (the legs' far
/// corners lie about 1.1 away).
const LANDER_RADIUS: f32 = 1.5;
/// Bound on the velocity one step's engine impulses, wind and the reset push can add (the push
/// adds up to 4 units/s, the main engine 0.5).
const MAX_KICK: f32 = 6.0;
/// Clearance kept on top of the motion bound before the flight substeps are used.
const CONTACT_MARGIN: f32 = 0.5;

/// Damping ratio of rapier's soft contacts (see `World::new`).
const CONTACT_DAMPING_RATIO: f32 = 1.0;

/// Box2D's hull after the reset's step, as a function of the push (Fx, Fy) in it. Box2D builds
/// the legs 0.63 units away from their joint anchors and snaps them into place during that step;
/// the snap lifts the hull and couples the push into a turn and a spin. Over 300 seeds (Gymnasium
/// 1.4 / Box2D 2.3.10, `lunar_lander` with g = −10) the hull's state after the step is linear in
/// the push to within 4e-6: centre of mass (W/2, H) + local centre + (0, g dt²) + `RESET_LIFT` +
/// `RESET_SHIFT_PER_FORCE` ⊙ F, angle `RESET_ANGLE` + `RESET_ANGLE_PER_FORCE` Fx, velocity g dt +
/// `RESET_VELOCITY_PER_FORCE` ⊙ F, spin `RESET_SPIN_PER_FORCE` Fx. The multibody's legs start in
/// place (a snap through rapier's reduced coordinates would not be Box2D's), so the reset's step
/// ends by putting the hull there (see `settle_as_after_box2d_reset`); before, the spin alone was
/// set, about the hull's origin, and a random flight's centre drifted 0.03 units/s off Box2D's.
const RESET_LIFT: f32 = 0.006134;
const RESET_SHIFT_PER_FORCE: [f32; 2] = [8.0764e-5, 8.06632e-5];
const RESET_ANGLE: f32 = 6.61e-6;
const RESET_ANGLE_PER_FORCE: f32 = -9.24994e-6;
const RESET_VELOCITY_PER_FORCE: [f32; 2] = [4.042799e-3, 4.033161e-3];
const RESET_SPIN_PER_FORCE: f32 = -4.578771e-4;

/// Box2D's joint angle magnitude of a fully extended leg (its limit on the motor's side).
const LEG_EXTENDED: f32 = 0.4;

/// Box2D's joint angle magnitude the legs start at (see `World::new`).
const INITIAL_LEG_ANGLE: f32 = 0.546;

/// The legs are built at angle ±0.05 (legs[0] at −0.05) and pybox2d's joint definition takes
/// the bodies' angle difference at creation as the joint's reference angle, so Box2D's joint
/// angle is (leg − hull) − side × 0.05 and its limits [0.4, 0.9], [−0.9, −0.4] hold the legs at
/// leg − hull ∈ [0.35, 0.85] and [−0.85, −0.35]. Rapier's joint angle is leg − hull; its limits
/// are Box2D's shifted by this reference (times the leg's side, −1 for legs[0]).
const LEG_REFERENCE_ANGLE: f32 = 0.05;

// LEG_JOINT_NOTE: the legs weigh 1/68 of the hull. Rapier solves impulse joints before contacts
// in each pass and its iterative solver barely converges at that mass ratio, so with impulse
// joints the ground folded the legs as if the 40-unit motors were not there (Box2D needs its
// 180 velocity iterations for the same reason). A multibody joint solves the legs in reduced
// coordinates with the articulated inertia of the whole lander, and the motor holds.

/// Damping factor of the leg motors' velocity constraint. Box2D's motor is a hard velocity
/// constraint bounded by the maximal torque. Rapier's velocity motor is soft (its damping acts like a
/// CFM): at 1e4 it let the legs fold under the lander's weight; 1e7 makes it as hard as Box2D's.
const LEG_MOTOR_DAMPING: f32 = 1.0e7;

/// Collision groups: Box2D's category bits 0x0001 (ground), 0x0010 (hull), 0x0020 (legs), with
/// hull and legs masked to collide with the ground only.
const GROUND_GROUP: Group = Group::GROUP_1;
const HULL_GROUP: Group = Group::GROUP_5;
const LEG_GROUP: Group = Group::GROUP_6;

/// Gymnasium's game-over listener (the hull touched the ground), driven by rapier's collision
/// events. The legs' flags are not events here: see `LegFlags`.
///
/// The flag is an atomic only because rapier requires event handlers to be `Sync`; the env steps
/// on one thread, so relaxed ordering is enough.
struct ContactListener {
    hull: ColliderHandle,
    game_over: AtomicBool,
}

impl EventHandler for ContactListener {
    fn handle_collision_event(
        &self,
        _bodies: &RigidBodySet,
        _colliders: &ColliderSet,
        event: CollisionEvent,
        _contact_pair: Option<&ContactPair>,
    ) {
        if event.started() && (event.collider1() == self.hull || event.collider2() == self.hull) {
            self.game_over.store(true, Ordering::Relaxed);
        }
    }

    fn handle_contact_force_event(
        &self,
        _dt: Real,
        _bodies: &RigidBodySet,
        _colliders: &ColliderSet,
        _contact_pair: &ContactPair,
        _total_force_magnitude: Real,
    ) {
    }

    fn handle_soft_body_tear_event(&self, _soft_bodies: &SoftBodySet, _event: &SoftBodyTearEvent) {}
}

/// Gymnasium's leg-contact flags, as Box2D sets them.
///
/// Gymnasium's `ContactDetector` sets a leg's flag on any `BeginContact` of that leg and clears it
/// on any `EndContact`: a plain boolean, not a count. Box2D calls them once per fixture pair (leg
/// and one terrain edge) when the pair starts or stops touching, so a foot that slides off one of
/// two edges it touches, or across a vertex onto the next edge, clears the flag while it still
/// rests on the ground, and a policy reading it believes itself airborne (the heuristic then fires
/// its engines again; in Box2D that lengthens its landings by about 20 steps on average).
///
/// Box2D updates its contacts at the start of each step, on the positions the previous step left,
/// and a polygon pair touches when their cores are closer than their two skins. Rapier's events
/// come from its own manifolds (a speculative margin, soft contacts), which start and stop on
/// another schedule, so the flags are computed here by Box2D's rule: at the start of each step,
/// the edges each leg's core is within `TOUCH_DISTANCE` of; if one it touched no longer is, the
/// flag clears (an `EndContact`), else if a new one is touched, it sets (a `BeginContact`).
/// Measured in Box2D with `tools/gym_compare/run.sh --check-flag-rule`, this rule agrees with
/// Gymnasium's flag on 99.1 % of the heuristic's leg-steps (see docs/fidelity.md).
#[derive(Clone, Copy, Debug, Default)]
struct LegFlags {
    /// Bit i: the leg touched `ground_colliders[i]` at the start of the last step.
    touched: [u16; 2],
    flag: [bool; 2],
}

/// Two `POLYGON_SKIN`s: Box2D's polygon-edge pairs touch when their cores are this close.
const TOUCH_DISTANCE: f32 = 2.0 * POLYGON_SKIN;

/// Pose and velocity of one body, in world units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyState {
    /// Body origin (for the hull: the point the spec's formulas call `lander.position`).
    pub position: [f32; 2],
    /// Orientation in (-π, π].
    pub angle: f32,
    /// Velocity of the centre of mass.
    pub linvel: [f32; 2],
    pub angvel: f32,
}

/// One episode's physics.
pub struct World {
    gravity: Vector,
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: DefaultBroadPhase,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    hull: RigidBodyHandle,
    legs: [RigidBodyHandle; 2],
    /// The lander's colliders: hull, legs[0], legs[1].
    lander_colliders: [ColliderHandle; 3],
    /// The terrain polyline's vertices.
    ground: [[f32; 2]; CHUNKS],
    leg_joints: [MultibodyJointHandle; 2],
    /// The moon's colliders: its bottom edge, then one per terrain edge.
    ground_colliders: [ColliderHandle; CHUNKS],
    listener: ContactListener,
    leg_flags: LegFlags,
    /// The hull's centre of mass in Box2D's body frame (the hull's rapier frame sits there).
    hull_centre: Vector,
    /// Box2D's per-body `m_sleepTime` for hull, legs[0], legs[1].
    sleep_time: [f32; 3],
    asleep: bool,
    /// Whether a step has run (the reset's own step always runs the full solver).
    stepped: bool,
    /// (linear, angular) velocities of hull, legs[0], legs[1] reported by the last step.
    velocities: [(Vector, f32); 3],
    /// Force and torque on the hull's centre of mass for the next step only.
    pending_force: Option<Vector>,
    pending_torque: Option<f32>,
    /// The multibody link index of hull, legs[0], legs[1].
    links: [usize; 3],
    /// Whether steps far from the ground may run as one substep (off only to compare).
    flight_steps: bool,
    /// Reused workspace for `apply_impulse_at` (no allocation per step).
    generalized_impulse: rapier2d::na::DVector<Real>,
    /// The hull angle, unwrapped like Box2D's integrated angle (rapier keeps a unit complex).
    hull_angle: f64,
    hull_angle_wrapped: f32,
}

/// A copy of the episode's physics at this moment, for the env's snapshots (`LunarLander::snapshot`).
///
/// Every rapier set is cloned whole: bodies and multibody (the generalized coordinates and
/// velocities are the legs' state), colliders, the broad phase's tree, the narrow phase's contact
/// graph with its manifolds and warm-start impulses, the islands. Only the pipeline is new: it
/// holds workspace buffers and memos keyed on the sets' epochs, and a fresh one primes itself on its
/// first step as after `World::new` (a cloned memo could match the restored epochs by accident).
/// `tests/snapshot.rs` checks that the copy steps on bit for bit like the original.
impl Clone for World {
    fn clone(&self) -> World {
        World {
            gravity: self.gravity,
            params: self.params,
            pipeline: PhysicsPipeline::new(),
            islands: self.islands.clone(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            impulse_joints: self.impulse_joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            soft_bodies: self.soft_bodies.clone(),
            ccd: self.ccd.clone(),
            hull: self.hull,
            legs: self.legs,
            lander_colliders: self.lander_colliders,
            ground: self.ground,
            leg_joints: self.leg_joints,
            ground_colliders: self.ground_colliders,
            listener: ContactListener {
                hull: self.listener.hull,
                game_over: AtomicBool::new(self.listener.game_over.load(Ordering::Relaxed)),
            },
            leg_flags: self.leg_flags,
            hull_centre: self.hull_centre,
            sleep_time: self.sleep_time,
            asleep: self.asleep,
            stepped: self.stepped,
            velocities: self.velocities,
            pending_force: self.pending_force,
            pending_torque: self.pending_torque,
            links: self.links,
            flight_steps: self.flight_steps,
            generalized_impulse: self.generalized_impulse.clone(),
            hull_angle: self.hull_angle,
            hull_angle_wrapped: self.hull_angle_wrapped,
        }
    }
}

fn v(x: f64, y: f64) -> Vector {
    Vector::new(x as f32, y as f32)
}

/// Angle of a rotation in (-π, π], through `libm` so it is the same natively and in wasm.
fn angle_of(rotation: &Rotation) -> f32 {
    libm::atan2f(rotation.sin(), rotation.cos())
}

impl World {
    /// Builds the moon, the lander and its legs for `terrain`, exactly where Gymnasium puts them.
    pub fn new(terrain: &Terrain, gravity: f32) -> World {
        let w = VIEWPORT_W / SCALE;
        let h = VIEWPORT_H / SCALE;
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let mut multibody_joints = MultibodyJointSet::new();
        let mut leg_joints = [MultibodyJointHandle::invalid(); 2];

        let ground_groups =
            InteractionGroups::new(GROUND_GROUP, Group::ALL, InteractionTestMode::And);
        let moon = bodies.insert(RigidBodyBuilder::fixed());
        let mut ground_colliders = [ColliderHandle::invalid(); CHUNKS];
        // Gymnasium's first moon fixture: the bottom edge with Box2D's default friction 0.2.
        ground_colliders[0] = colliders.insert_with_parent(
            ColliderBuilder::segment(v(0.0, 0.0), v(w, 0.0))
                .friction(0.2)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .restitution(0.0)
                .contact_skin(POLYGON_SKIN)
                .collision_groups(ground_groups),
            moon,
            &mut bodies,
        );
        // One collider per terrain edge, as Box2D's one fixture per edge: the legs' flags are
        // per edge (see `LegFlags`).
        for i in 0..CHUNKS - 1 {
            let p1 = v(terrain.chunk_x[i], terrain.smooth_y[i]);
            let p2 = v(terrain.chunk_x[i + 1], terrain.smooth_y[i + 1]);
            ground_colliders[i + 1] = colliders.insert_with_parent(
                ColliderBuilder::segment(p1, p2)
                    .friction(0.1)
                    .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                    .restitution(0.0)
                    .contact_skin(POLYGON_SKIN)
                    .collision_groups(ground_groups),
                moon,
                &mut bodies,
            );
        }

        let hull_points: Vec<Vector> = LANDER_POLY
            .iter()
            .map(|&(x, y)| v(x / SCALE, y / SCALE))
            .collect();
        // The hull's body frame sits at its centre of mass, not at Box2D's body origin: rapier's
        // free multibody root integrates its frame with velocities its dynamics treat as the
        // centre's, so with the frame at the origin a spinning hull's centre swung around it
        // (a side engine's kick moved the centre 21 % faster sideways than in Box2D).
        let hull_centre = ColliderBuilder::convex_hull(&hull_points)
            .expect("the lander polygon is convex")
            .density(5.0)
            .build()
            .mass_properties()
            .local_com;
        let hull = bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(v(w / 2.0, h) + hull_centre)
                // The env decides "asleep" itself with Box2D's rule (see `update_sleep`);
                // rapier's own sleeping would freeze bodies on a different criterion.
                .can_sleep(false),
        );
        let hull_points: Vec<Vector> = hull_points.iter().map(|p| *p - hull_centre).collect();
        let hull_collider = colliders.insert_with_parent(
            ColliderBuilder::convex_hull(&hull_points)
                .expect("the lander polygon is convex")
                .density(5.0)
                .friction(0.1)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .restitution(0.0)
                .contact_skin(POLYGON_SKIN)
                .collision_groups(InteractionGroups::new(
                    HULL_GROUP,
                    GROUND_GROUP,
                    InteractionTestMode::And,
                ))
                .active_events(ActiveEvents::COLLISION_EVENTS),
            hull,
            &mut bodies,
        );

        let mut legs = [hull; 2];
        let mut leg_colliders = [hull_collider; 2];
        for (k, side) in [-1.0f64, 1.0].into_iter().enumerate() {
            let leg = bodies.insert(
                RigidBodyBuilder::dynamic()
                    .translation(v(w / 2.0 - side * LEG_AWAY / SCALE, h))
                    .rotation((side * 0.05) as f32)
                    .can_sleep(false),
            );
            leg_colliders[k] = colliders.insert_with_parent(
                ColliderBuilder::cuboid((LEG_W / SCALE) as f32, (LEG_H / SCALE) as f32)
                    .density(1.0)
                    .friction(0.2)
                    .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                    .restitution(0.0)
                    .contact_skin(POLYGON_SKIN)
                    .collision_groups(InteractionGroups::new(
                        LEG_GROUP,
                        GROUND_GROUP,
                        InteractionTestMode::And,
                    )),
                leg,
                &mut bodies,
            );
            // Rapier's joint angle = leg angle - hull angle = Box2D's + the reference angle.
            // The motor drives each leg to its lowest pose; ground loads push it the other way
            // against 40 units of torque.
            let reference = side as f32 * LEG_REFERENCE_ANGLE;
            let limits = if side < 0.0 {
                [LEG_EXTENDED + reference, 0.9 + reference]
            } else {
                [-0.9 + reference, -LEG_EXTENDED + reference]
            };
            let joint = RevoluteJointBuilder::new()
                .local_anchor1(-hull_centre)
                .local_anchor2(v(side * LEG_AWAY / SCALE, LEG_DOWN / SCALE))
                .limits(limits)
                .motor_velocity((0.3 * side) as f32, LEG_MOTOR_DAMPING)
                .motor_max_force(LEG_SPRING_TORQUE as f32);
            // A multibody (reduced-coordinate) joint, not an impulse joint: see LEG_JOINT_NOTE.
            leg_joints[k] = multibody_joints
                .insert(hull, leg, joint, true)
                .expect("hull and legs form a tree");
            legs[k] = leg;
        }
        // Start the legs at the joint angles Box2D's solver snaps them to during the first step
        // (±0.54 after reset, measured); the reset's own step then runs the motor from there.
        {
            let (multibody, _) = multibody_joints
                .get_mut(leg_joints[0])
                .expect("the leg joint was just inserted");
            let mut displacement = vec![0.0; multibody.ndofs()];
            for (k, side) in [-1.0f32, 1.0].into_iter().enumerate() {
                let link = multibody
                    .links()
                    .find(|link| link.rigid_body_handle() == legs[k])
                    .expect("each leg is a link");
                displacement[link.assembly_id()] = -side * INITIAL_LEG_ANGLE + side * LEG_REFERENCE_ANGLE;
            }
            multibody.apply_displacements(&displacement);
            // Rapier gives every angular degree of freedom of a multibody a damping of 0.1 by
            // default (the hull's rotation and both leg joints); Box2D's bodies have none. The
            // hull lost 0.2 % of its spin per step to it.
            multibody.damping_mut().fill(0.0);
            // The step kicks the velocities with M⁻¹ Jᵀ (F, τ) before rapier runs (see
            // `kick_velocities`), the reset's push included: build M and J now.
            multibody.dof_inverse_inertia(&bodies);
        }
        let links = {
            let (multibody, _) = multibody_joints
                .get(leg_joints[0])
                .expect("the leg joint was just inserted");
            [hull, legs[0], legs[1]].map(|body| {
                multibody
                    .links()
                    .position(|link| link.rigid_body_handle() == body)
                    .expect("hull and legs are links")
            })
        };

        let mut params = IntegrationParameters {
            dt: (1.0 / FPS) as f32,
            num_solver_iterations: SOLVER_SUBSTEPS,
            ..IntegrationParameters::default()
        };
        // Critically damped contacts (rapier's default ζ = 10 is tuned for piles): with ζ = 10
        // the lander rocks on its feet for ever and never falls asleep; see the README.
        params.contact_softness.damping_ratio = CONTACT_DAMPING_RATIO;
        params.static_contact_softness.damping_ratio = CONTACT_DAMPING_RATIO;
        params.num_internal_pgs_iterations = PGS_ITERATIONS;

        World {
            gravity: Vector::new(0.0, gravity),
            params,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: DefaultBroadPhase::new(),
            narrow_phase: NarrowPhase::new(),
            bodies,
            colliders,
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints,
            leg_joints,
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            hull,
            legs,
            lander_colliders: [hull_collider, leg_colliders[0], leg_colliders[1]],
            ground: core::array::from_fn(|i| [terrain.chunk_x[i] as f32, terrain.smooth_y[i] as f32]),
            ground_colliders,
            listener: ContactListener {
                hull: hull_collider,
                game_over: AtomicBool::new(false),
            },
            leg_flags: LegFlags::default(),
            hull_centre,
            sleep_time: [0.0; 3],
            asleep: false,
            stepped: false,
            velocities: [(Vector::ZERO, 0.0); 3],
            pending_force: None,
            pending_torque: None,
            links,
            flight_steps: true,
            generalized_impulse: rapier2d::na::DVector::zeros(5),
            hull_angle: 0.0,
            hull_angle_wrapped: 0.0,
        }
    }

    /// A force on the hull's centre of mass during the next step only (Box2D clears forces
    /// after every step; rapier keeps them until reset, which `full_step` does). The force acts
    /// within its step, but rapier reports velocities as they were before the last substep, so
    /// the observation shows 7/8 of its effect at once and the rest a step later; for the
    /// reset push and the slowly varying wind that is immaterial.
    pub fn apply_force_to_center(&mut self, force: [f32; 2]) {
        let force = Vector::new(force[0], force[1]);
        self.pending_force = Some(self.pending_force.map_or(force, |f| f + force));
    }

    /// A torque on the hull during the next step only.
    pub fn apply_torque(&mut self, torque: f32) {
        self.pending_torque = Some(self.pending_torque.map_or(torque, |t| t + torque));
    }

    /// An instantaneous impulse on the hull at a world point (Box2D's `ApplyLinearImpulse`).
    ///
    /// The multibody's generalized velocities are its state, so the impulse is applied there:
    /// Δq̇ = M⁻¹ Jᵀ (j, r × j), with the hull's body Jacobian J and the articulated mass M, so the
    /// legs respond as the joints dictate.
    pub fn apply_impulse_at(&mut self, impulse: [f32; 2], point: [f32; 2]) {
        // From the pose: rapier updates a multibody link's world centre of mass only before its
        // last substep, so `center_of_mass()` lags the body by a substep (a whole step after a
        // free-flight step).
        let hull = &self.bodies[self.hull];
        let com = *hull.position() * hull.local_center_of_mass();
        let j = Vector::new(impulse[0], impulse[1]);
        let r = Vector::new(point[0], point[1]) - com;
        let angular = r.x * j.y - r.y * j.x;
        self.generalized_response(j, angular);
        let response = core::mem::take(&mut self.generalized_impulse);
        self.add_generalized_velocity(&response, 1.0);
        self.generalized_impulse = response;
    }

    /// Writes into `generalized_impulse` the generalized velocity change M⁻¹ Jᵀ (j, τ) of a linear
    /// impulse `j` on the hull's centre of mass and an angular impulse `τ`.
    fn generalized_response(&mut self, j: Vector, angular: f32) {
        let Some((multibody, _)) = self.multibody_joints.get(self.leg_joints[0]) else {
            return;
        };
        let jacobian = multibody.body_jacobian(self.links[0]);
        let ndofs = multibody.ndofs();
        self.generalized_impulse.resize_vertically_mut(ndofs, 0.0);
        for c in 0..ndofs {
            self.generalized_impulse[c] =
                jacobian[(0, c)] * j.x + jacobian[(1, c)] * j.y + jacobian[(2, c)] * angular;
        }
        multibody
            .inv_augmented_mass()
            .solve_mut(&mut self.generalized_impulse);
    }

    /// Adds `scale × change` to the multibody's generalized velocities.
    fn add_generalized_velocity(&mut self, change: &rapier2d::na::DVector<Real>, scale: f32) {
        if let Some((multibody, _)) = self.multibody_joints.get_mut(self.leg_joints[0]) {
            let mut velocities = multibody.generalized_velocity_mut();
            for c in 0..change.len() {
                velocities[c] += scale * change[c];
            }
        }
    }

    /// Advances the world by 1/50 s, then clears the one-step forces and applies the sleep rule.
    ///
    /// Box2D's step integrates the velocities first (v += dt (g + F/m)), then solves the
    /// contacts and joints, then moves the bodies with the new velocities. Rapier spreads
    /// gravity over its substeps, which moves a falling body by only 9/16 of g dt² per step
    /// (8 substeps) where Box2D moves it by g dt²; with the velocities rapier reports (from
    /// before its last substep) the lander sank 0.06 units/s slower than its observed velocity
    /// said, and descents lasted longer. So gravity's missing share goes into the velocities
    /// before the step and out after it (gravity itself stays in the substeps: fed in whole
    /// before the first one, it let a lander resting on a slope creep downhill, friction being
    /// bounded per substep by that substep's normal impulse), and forces are velocity kicks at
    /// the start of the step, as in Box2D.
    ///
    /// Far from the ground nothing but the engines' impulses, gravity and the legs' joints act,
    /// and the substeps buy no accuracy the solver needs: such a step runs as one substep, a
    /// fraction of the cost. Every step that could meet the ground, and the reset's own step,
    /// runs the full solver.
    pub fn step(&mut self) {
        self.update_leg_flags();
        let before = self.poses();
        let reset_force = if self.stepped { None } else { self.pending_force };
        let substeps = if self.flight_steps && self.stepped && !self.contact_possible() {
            1
        } else {
            SOLVER_SUBSTEPS
        };
        self.params.num_solver_iterations = substeps;
        // n substeps of gravity move a body by v dt + (n + 1) / (2n) g dt²; Box2D by v dt + g dt²
        // (its step adds g dt before moving). The rest, (n − 1) / (2n) g dt, goes into the
        // velocities before the step and comes out after it.
        let lead = (substeps as f32 - 1.0) / (2.0 * substeps as f32) * self.params.dt;
        self.kick_velocities(self.gravity * lead);
        self.run_pipeline(self.gravity);
        self.kick_velocities(-self.gravity * lead);
        self.stepped = true;
        self.measure_velocities(&before);
        if let Some(force) = reset_force {
            self.settle_as_after_box2d_reset(force);
        }
        let hull = &mut self.bodies[self.hull];
        let wrapped = angle_of(hull.rotation());
        let mut delta = (wrapped - self.hull_angle_wrapped) as f64;
        if delta > core::f64::consts::PI {
            delta -= core::f64::consts::TAU;
        } else if delta < -core::f64::consts::PI {
            delta += core::f64::consts::TAU;
        }
        self.hull_angle += delta;
        self.hull_angle_wrapped = wrapped;

        self.update_sleep();
    }

    /// Adds `uniform` to every body's velocity, and the pending force and torque on the hull as
    /// Box2D's step does (dt M⁻¹ Jᵀ (F, τ), before the bodies move; they are consumed). A velocity
    /// shared by every link is, in the multibody's coordinates, the root's linear velocity alone.
    fn kick_velocities(&mut self, uniform: Vector) {
        let dt = self.params.dt;
        let force = self.pending_force.take().unwrap_or(Vector::ZERO);
        let torque = self.pending_torque.take().unwrap_or(0.0);
        if force != Vector::ZERO || torque != 0.0 {
            self.generalized_response(force * dt, torque * dt);
            let response = core::mem::take(&mut self.generalized_impulse);
            self.add_generalized_velocity(&response, 1.0);
            self.generalized_impulse = response;
        }
        if let Some((multibody, _)) = self.multibody_joints.get_mut(self.leg_joints[0]) {
            let mut velocities = multibody.generalized_velocity_mut();
            velocities[0] += uniform.x;
            velocities[1] += uniform.y;
        }
    }

    fn run_pipeline(&mut self, gravity: Vector) {
        self.pipeline.step(
            gravity,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &self.listener,
        );
    }

    /// The rigid body of hull (0), legs[0] (1) or legs[1] (2).
    fn lander_body(&self, index: usize) -> RigidBodyHandle {
        [self.hull, self.legs[0], self.legs[1]][index]
    }

    /// Linear and angular velocity of hull (0), legs[0] (1) or legs[1] (2), as observed and as
    /// the sleep rule sees them (see `measure_velocities`).
    fn velocity(&self, index: usize) -> (Vector, f32) {
        self.velocities[index]
    }

    /// Ends the reset's step with the hull where Box2D's is after it (see `RESET_LIFT`): the
    /// whole lander moves rigidly (the legs keep their joint angles and joint velocities).
    fn settle_as_after_box2d_reset(&mut self, force: Vector) {
        let dt = self.params.dt;
        let start = Vector::new(VIEWPORT_W as f32 / SCALE as f32 / 2.0, VIEWPORT_H as f32 / SCALE as f32) + self.hull_centre;
        let centre = start
            + self.gravity * (dt * dt)
            + Vector::new(RESET_SHIFT_PER_FORCE[0] * force.x, RESET_LIFT + RESET_SHIFT_PER_FORCE[1] * force.y);
        let angle = RESET_ANGLE + RESET_ANGLE_PER_FORCE * force.x;
        let velocity = self.gravity * dt
            + Vector::new(RESET_VELOCITY_PER_FORCE[0] * force.x, RESET_VELOCITY_PER_FORCE[1] * force.y);
        let spin = RESET_SPIN_PER_FORCE * force.x;
        let Some((multibody, _)) = self.multibody_joints.get_mut(self.leg_joints[0]) else {
            return;
        };
        let mut displacement = [0.0; 5];
        if let Some(root) = multibody.links().next() {
            let coords = root.joint().coords();
            displacement[0] = centre.x - coords[0];
            displacement[1] = centre.y - coords[1];
            displacement[2] = angle - coords[2];
        }
        multibody.apply_displacements(&displacement[..multibody.ndofs()]);
        self.set_root_motion(velocity, spin, centre, false);
    }

    /// Gives the multibody's root (the hull's free joint: dofs vx, vy, ω of its centre of mass)
    /// this velocity and spin, the legs' joints none if `stop_legs`, then refreshes its inertia for
    /// the next kick and its bodies, and reports every lander body's velocity as the rigid motion
    /// about `centre`: v = v_c + ω × r.
    fn set_root_motion(&mut self, velocity: Vector, spin: f32, centre: Vector, stop_legs: bool) {
        if let Some((multibody, _)) = self.multibody_joints.get_mut(self.leg_joints[0]) {
            let mut dofs = multibody.generalized_velocity_mut();
            if stop_legs {
                dofs.fill(0.0);
            }
            dofs[0] = velocity.x;
            dofs[1] = velocity.y;
            dofs[2] = spin;
            multibody.dof_inverse_inertia(&self.bodies);
            multibody.update_rigid_bodies(&mut self.bodies, false);
        }
        let poses = self.poses();
        for (reported, (body_centre, _)) in self.velocities.iter_mut().zip(poses) {
            let r = body_centre - centre;
            *reported = (velocity + Vector::new(-spin * r.y, spin * r.x), spin);
        }
    }

    /// Centre of mass and rotation of hull, legs[0], legs[1], from each body's pose (rapier's own
    /// world centre of mass of a multibody link is updated only before its last substep).
    fn poses(&self) -> [(Vector, Rotation); 3] {
        core::array::from_fn(|index| {
            let body = &self.bodies[self.lander_body(index)];
            (*body.position() * body.local_center_of_mass(), *body.rotation())
        })
    }

    /// The velocities a step reports: how far each body's centre of mass moved and how far the
    /// body turned over the step, divided by dt. Box2D moves its bodies' centres with the
    /// velocities it reports (c' = c + v' dt) and reports the centre's velocity (the observation's
    /// `lander.linearVelocity`), so in flight this is Box2D's velocity exactly. In contact the
    /// multibody's velocity after the step is not what the bodies moved with: it holds gravity's
    /// lead (see `step`) and the motion of rapier's soft contacts, which push a resting body down
    /// and back up within a step (with gravity fed in before the step, a lander at rest on the pad
    /// read +0.07 units/s upwards for ever, above the sleep tolerance); Box2D leaves a resting
    /// body with none.
    fn measure_velocities(&mut self, before: &[(Vector, Rotation); 3]) {
        let inv_dt = 1.0 / self.params.dt;
        let after = self.poses();
        for (velocity, ((centre0, rot0), (centre1, rot1))) in
            self.velocities.iter_mut().zip(before.iter().zip(after.iter()))
        {
            let turn = rot0.inverse() * *rot1;
            *velocity = ((*centre1 - *centre0) * inv_dt, angle_of(&turn) * inv_dt);
        }
    }

    /// Whether any part of the lander could touch the ground during the next step: its bounding
    /// box, grown by how far it can move in one step and a safety margin, reaches below the
    /// highest terrain vertex of the edges beneath it.
    fn contact_possible(&self) -> bool {
        let mut min = [f32::MAX; 2];
        let mut max = [f32::MIN; 2];
        let mut speed: f32 = 0.0;
        for (index, collider) in self.lander_colliders.iter().enumerate() {
            let aabb = self.colliders[*collider].compute_aabb();
            min = [min[0].min(aabb.mins.x), min[1].min(aabb.mins.y)];
            max = [max[0].max(aabb.maxs.x), max[1].max(aabb.maxs.y)];
            let (linvel, angvel) = self.velocity(index);
            speed = speed.max(linvel.length() + angvel.abs() * LANDER_RADIUS);
        }
        let reach = (speed + MAX_KICK - self.gravity.y) * self.params.dt * 2.0 + CONTACT_MARGIN;
        let (x0, x1, y0) = (min[0] - reach, max[0] + reach, min[1] - reach);
        self.ground.windows(2).any(|edge| {
            edge[1][0] >= x0 && edge[0][0] <= x1 && (edge[0][1] >= y0 || edge[1][1] >= y0)
        }) || y0 <= 0.0
    }

    /// Applies `LegFlags`' rule to the positions the last step left. The legs' poses come from
    /// their bodies (a collider's pose is synced only inside rapier's step, and tests move the
    /// lander between steps); each leg collider sits at its body's origin.
    fn update_leg_flags(&mut self) {
        for k in 0..2 {
            let leg_pose = *self.bodies[self.legs[k]].position();
            let leg_shape = self.colliders[self.lander_colliders[1 + k]].shape();
            let reach = leg_shape.compute_aabb(&leg_pose).loosened(TOUCH_DISTANCE);
            let mut touched = 0u16;
            for (i, handle) in self.ground_colliders.iter().enumerate() {
                let edge = &self.colliders[*handle];
                if !reach.intersects(&edge.compute_aabb()) {
                    continue;
                }
                let close = rapier2d::parry::query::distance(&leg_pose, leg_shape, edge.position(), edge.shape())
                    .is_ok_and(|d| d.distance < TOUCH_DISTANCE);
                if close {
                    touched |= 1 << i;
                }
            }
            let before = self.leg_flags.touched[k];
            if before & !touched != 0 {
                self.leg_flags.flag[k] = false;
            } else if touched & !before != 0 {
                self.leg_flags.flag[k] = true;
            }
            self.leg_flags.touched[k] = touched;
        }
        self.toi_events();
    }

    /// Box2D's continuous collision (`b2World::SolveTOI`): a lander body that reaches an edge
    /// within a step is stopped at its time of impact (core distance 0.005 = max(slop, 2 skins −
    /// 3 slop), tolerance 0.00125) and the contact is updated there, so its `BeginContact` comes in
    /// that step, not at the start of the next. Box2D's solve leaves a body with no touching
    /// contact in free flight, so the end of its sweep is the free-flight pose, predicted here
    /// from the multibody's velocities (rapier's free root moves the hull's origin with them;
    /// the legs move rigidly with it). Measured on 300 random flights flown the same in both
    /// envs: the crash came one step later here in 151 flights, in 6 with this rule.
    fn toi_events(&mut self) {
        let Some((multibody, _)) = self.multibody_joints.get(self.leg_joints[0]) else { return };
        let q = multibody.generalized_velocity();
        let dt = self.params.dt;
        let vel = Vector::new(q[0], q[1]) + self.gravity * dt;
        let omega = q[2];
        let origin = self.bodies[self.hull].translation();
        let delta = Pose::new(origin + vel * dt, omega * dt) * Pose::new(-origin, 0.0);
        let target = 0.005 + 0.00125;
        for index in 0..3 {
            let pose = delta * *self.bodies[self.lander_body(index)].position();
            let shape = self.colliders[self.lander_colliders[index]].shape();
            let reach = shape.compute_aabb(&pose).loosened(TOUCH_DISTANCE);
            let already = if index == 0 { 0 } else { self.leg_flags.touched[index - 1] };
            for (i, handle) in self.ground_colliders.iter().enumerate() {
                if already & (1 << i) != 0 { continue; }
                let edge = &self.colliders[*handle];
                if reach.intersects(&edge.compute_aabb())
                    && rapier2d::parry::query::distance(&pose, shape, edge.position(), edge.shape()).is_ok_and(|d| d.distance < target)
                {
                    if index == 0 {
                        self.listener.game_over.store(true, Ordering::Relaxed);
                    } else {
                        self.leg_flags.flag[index - 1] = true;
                        self.leg_flags.touched[index - 1] |= 1 << i;
                    }
                }
            }
        }
    }

    /// Box2D 2.3's island-sleep rule (`b2Island::Solve`) on the lander's island (hull and legs;
    /// the static moon is not part of islands): every body's timer grows by dt while it is
    /// below both tolerances and restarts otherwise; when the smallest timer reaches
    /// `TIME_TO_SLEEP`, the island sleeps, which Gymnasium reads as "landed".
    fn update_sleep(&mut self) {
        let dt = self.params.dt;
        let mut min_sleep_time = f32::MAX;
        for index in 0..3 {
            let (linvel, angvel) = self.velocity(index);
            let timer = &mut self.sleep_time[index];
            if angvel * angvel > ANGULAR_SLEEP_TOLERANCE * ANGULAR_SLEEP_TOLERANCE
                || linvel.dot(linvel) > LINEAR_SLEEP_TOLERANCE * LINEAR_SLEEP_TOLERANCE
            {
                *timer = 0.0;
                min_sleep_time = 0.0;
            } else {
                *timer += dt;
                min_sleep_time = min_sleep_time.min(*timer);
            }
        }
        if min_sleep_time >= TIME_TO_SLEEP {
            self.asleep = true;
        }
    }

    /// Runs every step with the full solver when false (to measure what the one-substep path changes).
    pub fn set_flight_steps(&mut self, enabled: bool) {
        self.flight_steps = enabled;
    }

    /// Whether the lander's island is still awake (false once it came to rest).
    pub fn awake(&self) -> bool {
        !self.asleep
    }

    /// Whether the hull has touched the ground since the episode began.
    pub fn game_over(&self) -> bool {
        self.listener.game_over.load(Ordering::Relaxed)
    }

    /// Gymnasium's `legs[k].ground_contact`.
    pub fn leg_contact(&self, k: usize) -> bool {
        self.leg_flags.flag[k]
    }

    /// The hull's body-origin position, unwrapped angle, and velocities.
    pub fn hull_state(&self) -> (BodyState, f64) {
        (self.body_state(0), self.hull_angle)
    }

    fn body_state(&self, index: usize) -> BodyState {
        let body = &self.bodies[self.lander_body(index)];
        // The hull's position is Box2D's body origin (the spec's `lander.position`).
        let p = if index == 0 { *body.position() * -self.hull_centre } else { body.translation() };
        let (lv, angvel) = self.velocity(index);
        BodyState {
            position: [p.x, p.y],
            angle: angle_of(body.rotation()),
            linvel: [lv.x, lv.y],
            angvel,
        }
    }

    /// Box2D's joint angle of leg `k` (leg angle minus hull angle minus the reference angle,
    /// see `LEG_REFERENCE_ANGLE`), in (-π, π].
    pub fn leg_joint_angle(&self, k: usize) -> f32 {
        let hull = angle_of(self.bodies[self.hull].rotation());
        let leg = angle_of(self.bodies[self.legs[k]].rotation());
        let side = if k == 0 { -1.0 } else { 1.0 };
        let mut a = leg - hull - side * LEG_REFERENCE_ANGLE;
        if a > core::f32::consts::PI {
            a -= core::f32::consts::TAU;
        } else if a < -core::f32::consts::PI {
            a += core::f32::consts::TAU;
        }
        a
    }

    /// Moves the whole lander so that the hull has the given state, legs fully extended and moving
    /// rigidly with the hull. For tests and tools that need a precise starting situation; resets
    /// the sleep timers.
    pub fn set_hull_state(&mut self, position: [f32; 2], angle: f32, linvel: [f32; 2], angvel: f32) {
        let old = *self.bodies[self.hull].position();
        let new = Pose::new(Vector::new(position[0], position[1]) + Rotation::new(angle) * self.hull_centre, angle);
        let delta = new * old.inverse();
        let linvel = Vector::new(linvel[0], linvel[1]);
        let new_com = new * self.bodies[self.hull].local_center_of_mass();
        for handle in [self.hull, self.legs[0], self.legs[1]] {
            let body = &mut self.bodies[handle];
            let pose = delta * *body.position();
            body.set_position(pose, true);
            // Rigid motion about the hull's centre of mass: v = v_c + ω × r.
            let r = pose * body.local_center_of_mass() - new_com;
            body.set_linvel(linvel + Vector::new(-angvel * r.y, angvel * r.x), true);
            body.set_angvel(angvel, true);
        }
        // The multibody's generalized velocities are the real state (rigid-body velocities are
        // derived from them each step): root dofs (vx, vy, ω) first, then the two leg joints.
        if let Some((multibody, _)) = self.multibody_joints.get_mut(self.leg_joints[0]) {
            // Legs fully extended (at their motor-side limits), the pose they rest in.
            let mut displacement = vec![0.0; multibody.ndofs()];
            // The root's free joint keeps its angle as a coordinate and rebuilds its rotation
            // from it when it integrates; rapier copies only the body's translation and rotation
            // into the joint, so the angle coordinate must move too or the next step turns the
            // hull back to its old angle.
            if let Some(root) = multibody.links().next() {
                let coords = root.joint().coords();
                displacement[0] = new.translation.x - coords[0];
                displacement[1] = new.translation.y - coords[1];
                displacement[2] = angle - coords[2];
            }
            for link in multibody.links().skip(1) {
                let current = link.joint().coords()[2];
                let target = if current > 0.0 {
                    LEG_EXTENDED - LEG_REFERENCE_ANGLE
                } else {
                    -LEG_EXTENDED + LEG_REFERENCE_ANGLE
                };
                displacement[link.assembly_id()] = target - current;
            }
            multibody.apply_displacements(&displacement);
        }
        self.set_root_motion(linvel, angvel, new_com, true);
        self.hull_angle = angle as f64;
        self.hull_angle_wrapped = angle_of(&Rotation::new(angle));
        self.sleep_time = [0.0; 3];
        self.asleep = false;
    }

    /// World-space vertices of the hull polygon (in `LANDER_POLY` order).
    pub fn hull_polygon(&self) -> Vec<[f32; 2]> {
        let pose = self.bodies[self.hull].position();
        LANDER_POLY
            .iter()
            .map(|&(x, y)| {
                let p = pose * (v(x / SCALE, y / SCALE) - self.hull_centre);
                [p.x, p.y]
            })
            .collect()
    }

    /// World-space corners of leg `k`'s box (counter-clockwise from bottom-left).
    pub fn leg_polygon(&self, k: usize) -> Vec<[f32; 2]> {
        let pose = self.bodies[self.legs[k]].position();
        let (hx, hy) = (LEG_W / SCALE, LEG_H / SCALE);
        [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
            .iter()
            .map(|&(x, y)| {
                let p = pose * v(x, y);
                [p.x, p.y]
            })
            .collect()
    }

    /// Total mass of hull and legs (for tests of the spec's measured figures).
    pub fn masses(&self) -> [f32; 3] {
        [
            self.bodies[self.hull].mass(),
            self.bodies[self.legs[0]].mass(),
            self.bodies[self.legs[1]].mass(),
        ]
    }
}
