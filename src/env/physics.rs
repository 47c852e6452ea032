//! The rapier2d world of one episode: terrain, hull, legs on motorised revolute joints, the contact
//! listener (game over, leg contact) and Box2D's island-sleep rule ("the lander is not awake").
//!
//! Gymnasium builds a fresh Box2D world on every reset so that an episode never depends on the
//! previous one; [`World::new`] does the same with a fresh set of rapier structures. Within an
//! episode nothing is allocated per step beyond what rapier keeps in its own reused buffers.

use core::sync::atomic::{AtomicBool, AtomicU32, Ordering};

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

/// Position share of a step's constant acceleration under `SOLVER_SUBSTEPS` substeps of
/// semi-implicit Euler: the position advances by v dt + (n + 1) / (2n) a dt², 9/16 for n = 8.
const POSITION_SHARE: f32 = (SOLVER_SUBSTEPS as f32 + 1.0) / (2.0 * SOLVER_SUBSTEPS as f32);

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

/// Joint angle magnitude of a fully extended leg (its limit on the motor's side).
const LEG_EXTENDED: f32 = 0.4;

/// Joint angle magnitude the legs start at (see `World::new`).
const INITIAL_LEG_ANGLE: f32 = 0.546;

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

/// Gymnasium's contact listener, driven by rapier's collision events.
///
/// Flags are atomics only because rapier requires event handlers to be `Sync`; the env steps on
/// one thread, so relaxed ordering is enough.
struct ContactListener {
    hull: ColliderHandle,
    legs: [ColliderHandle; 2],
    game_over: AtomicBool,
    /// Number of ground colliders each leg touches.
    leg_contacts: [AtomicU32; 2],
}

impl EventHandler for ContactListener {
    fn handle_collision_event(
        &self,
        _bodies: &RigidBodySet,
        _colliders: &ColliderSet,
        event: CollisionEvent,
        _contact_pair: Option<&ContactPair>,
    ) {
        let involves = |handle: ColliderHandle| {
            event.collider1() == handle || event.collider2() == handle
        };
        if event.started() && involves(self.hull) {
            self.game_over.store(true, Ordering::Relaxed);
        }
        // Gymnasium's flag is a plain boolean that any EndContact clears, even while the leg
        // still touches the neighbouring terrain edge. Box2D's contacts persist, so that rarely
        // matters there; rapier's contacts flicker at the speculative margin while a foot rests
        // across an edge vertex, and the plain boolean then loses the contact of resting legs
        // (the heuristic, believing itself airborne, never settles). Counting the touching
        // edges per leg keeps the flag true exactly while the leg touches the ground.
        for (leg, count) in self.legs.iter().zip(&self.leg_contacts) {
            if involves(*leg) {
                if event.started() {
                    count.fetch_add(1, Ordering::Relaxed);
                } else {
                    // Saturating: a Stopped without its Started (never expected) must not wrap.
                    let _ = count.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |c| {
                        Some(c.saturating_sub(1))
                    });
                }
            }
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
    listener: ContactListener,
    /// Box2D's per-body `m_sleepTime` for hull, legs[0], legs[1].
    sleep_time: [f32; 3],
    asleep: bool,
    /// Whether a step has run, so the multibody's Jacobians and mass matrix exist.
    dynamics_ready: bool,
    /// Force and torque on the hull's centre of mass for the next step only.
    pending_force: Option<Vector>,
    pending_torque: Option<f32>,
    /// The multibody link index of hull, legs[0], legs[1].
    links: [usize; 3],
    /// Velocities (linear, angular) of hull, legs[0], legs[1] after a free-flight step, as the
    /// substepped solver reports them (see `flight_step`); `None` after a full step, whose
    /// rigid-body velocities are read directly.
    flight_velocities: Option<[(Vector, f32); 3]>,
    /// Whether steps far from the ground may run as `flight_step` (off only to compare).
    flight_steps: bool,
    /// Reused workspace: the generalized acceleration of a free-flight step.
    flight_acceleration: rapier2d::na::DVector<Real>,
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
            listener: ContactListener {
                hull: self.listener.hull,
                legs: self.listener.legs,
                game_over: AtomicBool::new(self.listener.game_over.load(Ordering::Relaxed)),
                leg_contacts: core::array::from_fn(|k| AtomicU32::new(self.listener.leg_contacts[k].load(Ordering::Relaxed))),
            },
            sleep_time: self.sleep_time,
            asleep: self.asleep,
            dynamics_ready: self.dynamics_ready,
            pending_force: self.pending_force,
            pending_torque: self.pending_torque,
            links: self.links,
            flight_velocities: self.flight_velocities,
            flight_steps: self.flight_steps,
            flight_acceleration: self.flight_acceleration.clone(),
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
        // Gymnasium's first moon fixture: the bottom edge with Box2D's default friction 0.2.
        colliders.insert_with_parent(
            ColliderBuilder::segment(v(0.0, 0.0), v(w, 0.0))
                .friction(0.2)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .restitution(0.0)
                .contact_skin(POLYGON_SKIN)
                .collision_groups(ground_groups),
            moon,
            &mut bodies,
        );
        // One collider per terrain edge, as Box2D's one fixture per edge: contact events are
        // per edge, which keeps the plain-boolean leg-contact quirk of the original.
        for i in 0..terrain.chunk_x.len() - 1 {
            let p1 = v(terrain.chunk_x[i], terrain.smooth_y[i]);
            let p2 = v(terrain.chunk_x[i + 1], terrain.smooth_y[i + 1]);
            colliders.insert_with_parent(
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

        let hull = bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(v(w / 2.0, h))
                // The env decides "asleep" itself with Box2D's rule (see `update_sleep`);
                // rapier's own sleeping would freeze bodies on a different criterion.
                .can_sleep(false),
        );
        let hull_points: Vec<Vector> = LANDER_POLY
            .iter()
            .map(|&(x, y)| v(x / SCALE, y / SCALE))
            .collect();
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
                    ))
                    .active_events(ActiveEvents::COLLISION_EVENTS),
                leg,
                &mut bodies,
            );
            // Joint angle = leg angle - hull angle, as in Box2D. The motor drives each leg to
            // its lowest pose; ground loads push it the other way against 40 units of torque.
            let limits = if side < 0.0 {
                [LEG_EXTENDED, 0.9]
            } else {
                [-0.9, -LEG_EXTENDED]
            };
            let joint = RevoluteJointBuilder::new()
                .local_anchor1(Vector::ZERO)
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
                displacement[link.assembly_id()] = -side * INITIAL_LEG_ANGLE;
            }
            multibody.apply_displacements(&displacement);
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
            listener: ContactListener {
                hull: hull_collider,
                legs: leg_colliders,
                game_over: AtomicBool::new(false),
                leg_contacts: [AtomicU32::new(0), AtomicU32::new(0)],
            },
            sleep_time: [0.0; 3],
            asleep: false,
            dynamics_ready: false,
            pending_force: None,
            pending_torque: None,
            links,
            flight_velocities: None,
            flight_steps: true,
            flight_acceleration: rapier2d::na::DVector::zeros(5),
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
    /// legs respond as the joints dictate. (A one-step force would not do: rapier builds the
    /// first substep's multibody accelerations from the previous step's forces, so 1/8 of it
    /// would arrive a step late.) Before the first step has built M, it falls back to a force.
    pub fn apply_impulse_at(&mut self, impulse: [f32; 2], point: [f32; 2]) {
        let com = self.bodies[self.hull].center_of_mass();
        let j = Vector::new(impulse[0], impulse[1]);
        let r = Vector::new(point[0], point[1]) - com;
        let angular = r.x * j.y - r.y * j.x;
        if !self.dynamics_ready {
            let inv_dt = 1.0 / self.params.dt;
            self.bodies[self.hull].add_force_at_point(j * inv_dt, com + r, true);
            return;
        }
        if self.generalized_response(j, angular) {
            let response = core::mem::take(&mut self.generalized_impulse);
            self.add_generalized_velocity(&response, 1.0);
            self.generalized_impulse = response;
        }
    }

    /// Writes into `generalized_impulse` the generalized velocity change M⁻¹ Jᵀ (j, τ) of a linear
    /// impulse `j` on the hull's centre of mass and an angular impulse `τ`; false (and nothing
    /// written) before the first step has built M.
    fn generalized_response(&mut self, j: Vector, angular: f32) -> bool {
        if !self.dynamics_ready {
            return false;
        }
        let Some((multibody, _)) = self.multibody_joints.get(self.leg_joints[0]) else {
            return false;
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
        true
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
    /// Far from the ground nothing but gravity, the hull's forces, the engines' impulses and the
    /// legs' joints act, and the substeps buy no accuracy the solver needs: such a step runs
    /// as one `flight_step`, a fraction of the cost (see `flight_step` for how it keeps the
    /// substepped trajectory). Every step that could meet the ground runs the full solver.
    pub fn step(&mut self) {
        if self.flight_steps && self.dynamics_ready && !self.contact_possible() {
            self.flight_step();
        } else {
            self.full_step();
        }
        self.dynamics_ready = true;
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

    /// One step of the full solver (`SOLVER_SUBSTEPS` substeps), forces applied through rapier.
    fn full_step(&mut self) {
        let hull = &mut self.bodies[self.hull];
        if let Some(force) = self.pending_force.take() {
            hull.add_force(force, true);
        }
        if let Some(torque) = self.pending_torque.take() {
            hull.add_torque(torque, true);
        }
        self.params.num_solver_iterations = SOLVER_SUBSTEPS;
        self.run_pipeline(self.gravity);
        let hull = &mut self.bodies[self.hull];
        hull.reset_forces(false);
        hull.reset_torques(false);
        self.flight_velocities = None;
    }

    /// One free-flight step: a single solver substep that reproduces the substepped one.
    ///
    /// With no contact, the step's accelerations (gravity, wind and turbulence) are known
    /// beforehand: a = (0, g, 0, …) for gravity (it moves every link alike) plus M⁻¹ Jᵀ (F, τ).
    /// `SOLVER_SUBSTEPS` substeps of semi-implicit Euler move the bodies by v dt + 9/16 a dt² and
    /// end at v + a dt; one substep would move them by v dt + a dt². So the step runs without
    /// gravity or forces on 9/16 of the velocity change and the remaining 7/16 is added after
    /// it. Rapier reports rigid-body velocities as they were before its last substep, i.e. with
    /// 7/8 of the change; the velocities reported here are the same, so observations and the
    /// sleep rule see what the full solver would show. The joints (motors and limits) are
    /// solved by rapier as in every step.
    fn flight_step(&mut self) {
        let dt = self.params.dt;
        let force = self.pending_force.take().unwrap_or(Vector::ZERO);
        let torque = self.pending_torque.take().unwrap_or(0.0);
        let ndofs = self
            .multibody_joints
            .get(self.leg_joints[0])
            .map_or(0, |(multibody, _)| multibody.ndofs());
        self.flight_acceleration.resize_vertically_mut(ndofs, 0.0);
        self.flight_acceleration.fill(0.0);
        if force != Vector::ZERO || torque != 0.0 {
            if self.generalized_response(force, torque) {
                self.flight_acceleration.copy_from(&self.generalized_impulse);
            }
        }
        self.flight_acceleration[1] += self.gravity.y;
        self.flight_acceleration[0] += self.gravity.x;
        let acceleration = core::mem::replace(&mut self.flight_acceleration, rapier2d::na::DVector::zeros(0));
        self.add_generalized_velocity(&acceleration, POSITION_SHARE * dt);
        self.params.num_solver_iterations = 1;
        self.run_pipeline(Vector::ZERO);
        self.add_generalized_velocity(&acceleration, (1.0 - POSITION_SHARE) * dt);

        let reported_lag = dt / SOLVER_SUBSTEPS as f32;
        let mut velocities = [(Vector::ZERO, 0.0); 3];
        if let Some((multibody, _)) = self.multibody_joints.get(self.leg_joints[0]) {
            let q_dot = multibody.generalized_velocity();
            for (out, &link) in velocities.iter_mut().zip(&self.links) {
                let jacobian = multibody.body_jacobian(link);
                let mut v = [0.0f32; 3];
                for (r, value) in v.iter_mut().enumerate() {
                    for c in 0..q_dot.len() {
                        *value += jacobian[(r, c)] * (q_dot[c] - reported_lag * acceleration[c]);
                    }
                }
                *out = (Vector::new(v[0], v[1]), v[2]);
            }
        }
        self.flight_acceleration = acceleration;
        self.flight_velocities = Some(velocities);
    }

    /// The rigid body of hull (0), legs[0] (1) or legs[1] (2).
    fn lander_body(&self, index: usize) -> RigidBodyHandle {
        [self.hull, self.legs[0], self.legs[1]][index]
    }

    /// Linear and angular velocity of hull (0), legs[0] (1) or legs[1] (2), as observed.
    fn velocity(&self, index: usize) -> (Vector, f32) {
        match &self.flight_velocities {
            Some(velocities) => velocities[index],
            None => {
                let body = &self.bodies[self.lander_body(index)];
                (body.linvel(), body.angvel())
            }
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

    /// Runs every step with the full solver when false (to measure what `flight_step` changes).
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
        self.listener.leg_contacts[k].load(Ordering::Relaxed) > 0
    }

    /// The hull's body-origin position, unwrapped angle, and velocities.
    pub fn hull_state(&self) -> (BodyState, f64) {
        (self.body_state(0), self.hull_angle)
    }

    fn body_state(&self, index: usize) -> BodyState {
        let body = &self.bodies[self.lander_body(index)];
        let p = body.translation();
        let (lv, angvel) = self.velocity(index);
        BodyState {
            position: [p.x, p.y],
            angle: angle_of(body.rotation()),
            linvel: [lv.x, lv.y],
            angvel,
        }
    }

    /// The joint angle (leg angle minus hull angle) of leg `k`, in (-π, π].
    pub fn leg_joint_angle(&self, k: usize) -> f32 {
        let hull = angle_of(self.bodies[self.hull].rotation());
        let leg = angle_of(self.bodies[self.legs[k]].rotation());
        let mut a = leg - hull;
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
        let new = Pose::new(Vector::new(position[0], position[1]), angle);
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
            for link in multibody.links().skip(1) {
                let current = link.joint().coords()[2];
                let target = if current > 0.0 { LEG_EXTENDED } else { -LEG_EXTENDED };
                displacement[link.assembly_id()] = target - current;
            }
            multibody.apply_displacements(&displacement);
            let mut velocities = multibody.generalized_velocity_mut();
            velocities.fill(0.0);
            velocities[0] = linvel.x;
            velocities[1] = linvel.y;
            velocities[2] = angvel;
        }
        self.hull_angle = angle as f64;
        self.hull_angle_wrapped = angle_of(&Rotation::new(angle));
        self.sleep_time = [0.0; 3];
        self.asleep = false;
        self.flight_velocities = None;
    }

    /// World-space vertices of the hull polygon (in `LANDER_POLY` order).
    pub fn hull_polygon(&self) -> Vec<[f32; 2]> {
        let pose = self.bodies[self.hull].position();
        LANDER_POLY
            .iter()
            .map(|&(x, y)| {
                let p = pose * v(x / SCALE, y / SCALE);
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
