/* The compiled core of BusPhysics.step (agents/sim/physics.py), issue 17 part 2.
 *
 * physics.py's numpy code is the reference. This file repeats its arithmetic servo by servo, in
 * the same order of operations (built with -ffp-contract=off, so no fused multiply-add changes
 * a bit), on the arrays BusPhysics keeps: they are bound once, through the buffer protocol, and
 * updated in place, so the Python side (refresh, hold_position, latch, trip_watchdog, _present)
 * reads and writes the very memory this file steps. tests/test_sim_physics_core.py steps both
 * implementations side by side. What stays in Python: the control-table decoding, the latch
 * decisions (they need the Shutdown bits and the Temperature Limit; entered only when this code
 * flags a candidate) and any world it does not know (the URDF arm: pinocchio).
 *
 * One step of a bus:
 *   before_world  the profile, the goal, the edge controller, velocity PI, PWM, the DC motor and
 *                 the torque and damping per world joint (BusPhysics._step_numpy up to world.step)
 *   world         a LinkWorld (plant.py) or a SingleLinkWorld (single_link.py), or Python's
 *   after_world   Present Current / voltage and _protect's integrators and trip candidates
 * Units as in the Python names: ticks, rad, rad/s, A, N m, s; "fraction" is of full voltage.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

/* Operating Mode register values (agents/dynamixel/modes.py). */
enum { MODE_CURRENT = 0, MODE_VELOCITY = 1, MODE_POSITION = 3, MODE_EXT = 4, MODE_CBP = 5, MODE_PWM = 16 };
/* physics.py's module constants. */
#define OVERLOAD_FRACTION 0.8
#define OVERLOAD_TRIP_S 3.0
#define AMBIENT_C 25.0
#define THERMAL_RISE_AT_STALL_C 55.0
#define THERMAL_TAU_S 120.0
/* BusPhysics._mode_flags, written by _update_masks: the "any servo ..." shortcuts of step(). */
enum { ANY_PROFILE = 0, ANY_POS3 = 1, ANY_VEL = 2, ANY_PWM = 3, N_FLAGS = 4 };
/* What steps the world: Python (world.step between the two halves), a LinkWorld, a SingleLinkWorld. */
enum { WORLD_PYTHON = 0, WORLD_LINK = 1, WORLD_SINGLE_LINK = 2 };
/* How servos map onto joints (BusPhysics.step's three branches). */
enum { JOINTS_IDENTITY = 0, JOINTS_UNIQUE = 1, JOINTS_SHARED = 2 };

typedef struct {
    PyObject_HEAD
    Py_ssize_t n, n_joints;
    double dt_s;
    int world_kind, joints;
    /* SingleLinkWorld's constants (its __init__). */
    double gravity_amplitude_n_m, obstacle_rad, side, k_n_m_per_rad, c_n_m_s_per_rad, v_s_rad_s;
    int has_gravity, has_obstacle;
    /* per servo: BusPhysics */
    double *i_stall, *w0, *kt, *rpt, *direction, *turn_rad, *full, *emf_a_s_per_rad;
    double *goal_ticks, *traj_ticks, *traj_vel, *profile_ticks_s, *profile_acc_ticks_s2;
    double *goal_current_a, *goal_pwm, *goal_velocity, *pwm_limit, *kvp, *kvi, *vel_integral;
    double *current_a, *voltage, *temperature_c, *overload_s, *watchdog_s, *last_comm_s;
    int64_t *joint, *mode_flags;
    unsigned char *torque_on, *watchdog_tripped, *over, *wd;
    /* per servo: its EdgeController (edge.py) */
    double *kp, *ki, *kd, *e_current_limit_a, *e_goal_position_rad, *e_goal_current_a, *u_a;
    double *e_damping, *prev_error, *prev_position, *derivative, *integral;
    int64_t *e_mode;
    /* per joint: the world and the torque / damping handed to it */
    double *q, *dq, *torque_n_m, *damping_n_m_s_per_rad, *external_n_m;
    double *inertia_kg_m2, *viscous_n_m_s_per_rad, *coulomb_n_m, *contact_n_m, *ddq_last;
    double *hold_q_rad, *hand_k, *hand_d, *hand_max_n_m, *hand_spring_n_m;
    /* per servo: what only the present values need (BusPhysics._present) */
    double *homing_ticks, *vel_unit, *supply_v, *cur_unit;
    int64_t *mode, *present_raw;
    unsigned char *measures;
    /* scratch per servo, kept from before_world to after_world */
    double *i_drive, *b_servo;
    Py_buffer *views;
    int n_views;
} Core;

/* ---- binding ------------------------------------------------------------------------------ */
enum { LEN_SERVO, LEN_JOINT, LEN_FLAGS, LEN_PRESENT };
/* The rows of BusPhysics._present_raw, in the order _present returns them. */
enum { P_POS, P_VEL, P_CUR, P_PWM, P_STATUS, P_PTRAJ, P_VOLT, P_TEMP, P_VTRAJ, N_PRESENT };
/* which world kinds need a field: a bit per kind */
enum { FOR_SINGLE = 1 << WORLD_SINGLE_LINK, FOR_BUILTIN = (1 << WORLD_LINK) | FOR_SINGLE, FOR_ALL = 1 | FOR_BUILTIN };

typedef struct {
    const char *key; /* the key in the dict BusPhysics._core_arrays() returns */
    char type;       /* 'd' float64, 'q' int64, '?' bool */
    int len;
    int worlds; /* bit mask of the world kinds that need it */
    size_t offset;
} Field;

#define F(key, type, len, worlds, member) {key, type, len, worlds, offsetof(Core, member)}
static const Field FIELDS[] = {
    F("i_stall", 'd', LEN_SERVO, FOR_ALL, i_stall),
    F("w0", 'd', LEN_SERVO, FOR_ALL, w0),
    F("kt", 'd', LEN_SERVO, FOR_ALL, kt),
    F("rpt", 'd', LEN_SERVO, FOR_ALL, rpt),
    F("direction", 'd', LEN_SERVO, FOR_ALL, direction),
    F("_turn_rad", 'd', LEN_SERVO, FOR_ALL, turn_rad),
    F("_full", 'd', LEN_SERVO, FOR_ALL, full),
    F("_emf_a_s_per_rad", 'd', LEN_SERVO, FOR_ALL, emf_a_s_per_rad),
    F("goal_ticks", 'd', LEN_SERVO, FOR_ALL, goal_ticks),
    F("traj_ticks", 'd', LEN_SERVO, FOR_ALL, traj_ticks),
    F("traj_vel", 'd', LEN_SERVO, FOR_ALL, traj_vel),
    F("profile_ticks_s", 'd', LEN_SERVO, FOR_ALL, profile_ticks_s),
    F("profile_acc_ticks_s2", 'd', LEN_SERVO, FOR_ALL, profile_acc_ticks_s2),
    F("goal_current_a", 'd', LEN_SERVO, FOR_ALL, goal_current_a),
    F("goal_pwm", 'd', LEN_SERVO, FOR_ALL, goal_pwm),
    F("goal_velocity", 'd', LEN_SERVO, FOR_ALL, goal_velocity),
    F("pwm_limit", 'd', LEN_SERVO, FOR_ALL, pwm_limit),
    F("kvp", 'd', LEN_SERVO, FOR_ALL, kvp),
    F("kvi", 'd', LEN_SERVO, FOR_ALL, kvi),
    F("vel_integral", 'd', LEN_SERVO, FOR_ALL, vel_integral),
    F("current_a", 'd', LEN_SERVO, FOR_ALL, current_a),
    F("voltage", 'd', LEN_SERVO, FOR_ALL, voltage),
    F("temperature_c", 'd', LEN_SERVO, FOR_ALL, temperature_c),
    F("overload_s", 'd', LEN_SERVO, FOR_ALL, overload_s),
    F("watchdog_s", 'd', LEN_SERVO, FOR_ALL, watchdog_s),
    F("last_comm_s", 'd', LEN_SERVO, FOR_ALL, last_comm_s),
    F("joint", 'q', LEN_SERVO, FOR_ALL, joint),
    F("homing_ticks", 'd', LEN_SERVO, FOR_ALL, homing_ticks),
    F("vel_unit", 'd', LEN_SERVO, FOR_ALL, vel_unit),
    F("supply_v", 'd', LEN_SERVO, FOR_ALL, supply_v),
    F("_cur_unit", 'd', LEN_SERVO, FOR_ALL, cur_unit),
    F("mode", 'q', LEN_SERVO, FOR_ALL, mode),
    F("_present_raw", 'q', LEN_PRESENT, FOR_ALL, present_raw),
    F("_measures", '?', LEN_SERVO, FOR_ALL, measures),
    F("_mode_flags", 'q', LEN_FLAGS, FOR_ALL, mode_flags),
    F("torque_on", '?', LEN_SERVO, FOR_ALL, torque_on),
    F("watchdog_tripped", '?', LEN_SERVO, FOR_ALL, watchdog_tripped),
    F("_over", '?', LEN_SERVO, FOR_ALL, over),
    F("_wd", '?', LEN_SERVO, FOR_ALL, wd),
    F("edge.kp", 'd', LEN_SERVO, FOR_ALL, kp),
    F("edge.ki", 'd', LEN_SERVO, FOR_ALL, ki),
    F("edge.kd", 'd', LEN_SERVO, FOR_ALL, kd),
    F("edge.current_limit_a", 'd', LEN_SERVO, FOR_ALL, e_current_limit_a),
    F("edge.goal_position_rad", 'd', LEN_SERVO, FOR_ALL, e_goal_position_rad),
    F("edge.goal_current_a", 'd', LEN_SERVO, FOR_ALL, e_goal_current_a),
    F("edge.u_a", 'd', LEN_SERVO, FOR_ALL, u_a),
    F("edge.damping_a_s_per_rad", 'd', LEN_SERVO, FOR_ALL, e_damping),
    F("edge._prev_error", 'd', LEN_SERVO, FOR_ALL, prev_error),
    F("edge._prev_position", 'd', LEN_SERVO, FOR_ALL, prev_position),
    F("edge._derivative", 'd', LEN_SERVO, FOR_ALL, derivative),
    F("edge._integral", 'd', LEN_SERVO, FOR_ALL, integral),
    F("edge.mode", 'q', LEN_SERVO, FOR_ALL, e_mode),
    F("world.q_rad", 'd', LEN_JOINT, FOR_ALL, q),
    F("world.dq_rad_s", 'd', LEN_JOINT, FOR_ALL, dq),
    F("_torque_n_m", 'd', LEN_JOINT, FOR_ALL, torque_n_m),
    F("_damping_n_m_s_per_rad", 'd', LEN_JOINT, FOR_ALL, damping_n_m_s_per_rad),
    F("world.external_torque_n_m", 'd', LEN_JOINT, FOR_BUILTIN, external_n_m),
    F("world.inertia_kg_m2", 'd', LEN_JOINT, FOR_BUILTIN, inertia_kg_m2),
    F("world.viscous_n_m_s_per_rad", 'd', LEN_JOINT, FOR_BUILTIN, viscous_n_m_s_per_rad),
    F("world.coulomb_n_m", 'd', LEN_JOINT, FOR_SINGLE, coulomb_n_m),
    F("world._contact", 'd', LEN_JOINT, FOR_SINGLE, contact_n_m),
    F("world._ddq_last", 'd', LEN_JOINT, FOR_SINGLE, ddq_last),
    F("world.hand.hold_q_rad", 'd', LEN_JOINT, FOR_SINGLE, hold_q_rad),
    F("world.hand.stiffness_n_m_per_rad", 'd', LEN_JOINT, FOR_SINGLE, hand_k),
    F("world.hand.damping_n_m_s_per_rad", 'd', LEN_JOINT, FOR_SINGLE, hand_d),
    F("world.hand.max_torque_n_m", 'd', LEN_JOINT, FOR_SINGLE, hand_max_n_m),
    F("world.hand.spring_torque_n_m", 'd', LEN_JOINT, FOR_SINGLE, hand_spring_n_m),
};
#undef F
#define N_FIELDS ((int)(sizeof(FIELDS) / sizeof(FIELDS[0])))

static int bind(Core *c, PyObject *arrays, const Field *f) {
    PyObject *obj = PyDict_GetItemString(arrays, f->key); /* borrowed */
    if (obj == NULL) {
        PyErr_Format(PyExc_KeyError, "_physics_core: no array %s", f->key);
        return -1;
    }
    Py_buffer *view = &c->views[c->n_views];
    if (PyObject_GetBuffer(obj, view, PyBUF_WRITABLE | PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0) {
        return -1;
    }
    c->n_views++;
    Py_ssize_t want = f->len == LEN_SERVO     ? c->n
                      : f->len == LEN_JOINT   ? c->n_joints
                      : f->len == LEN_PRESENT ? N_PRESENT * c->n
                                              : N_FLAGS;
    const char *fmt = view->format;
    if (fmt[0] == '<' || fmt[0] == '=' || fmt[0] == '@') {
        fmt++;
    }
    Py_ssize_t size = f->type == '?' ? 1 : 8;
    int type_ok = f->type == 'q' ? (fmt[0] == 'q' || (fmt[0] == 'l' && sizeof(long) == 8)) : fmt[0] == f->type;
    if (!type_ok || fmt[1] != '\0' || view->itemsize != size || view->ndim != 1 || view->shape[0] != want) {
        PyErr_Format(PyExc_TypeError, "_physics_core: %s must be a contiguous 1-D array of %zd '%c' items, "
                     "got '%s' x %zd", f->key, want, f->type, view->format, view->ndim == 1 ? view->shape[0] : -1);
        return -1;
    }
    *(void **)((char *)c + f->offset) = view->buf;
    return 0;
}

static void core_dealloc(Core *c) {
    for (int i = 0; i < c->n_views; i++) {
        PyBuffer_Release(&c->views[i]);
    }
    PyMem_Free(c->views);
    PyMem_Free(c->i_drive);
    Py_TYPE(c)->tp_free((PyObject *)c);
}

static PyObject *core_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"arrays", "n", "n_joints", "dt_s", "world_kind", "joints", "single_link", NULL};
    PyObject *arrays;
    Py_ssize_t n, n_joints;
    double dt_s;
    int world_kind, joints;
    /* SingleLinkWorld: (gravity amplitude, has gravity, has obstacle, obstacle, side, k, c, v_s) */
    double g = 0.0, obstacle = 0.0, side = 1.0, k = 0.0, cc = 0.0, v_s = 0.0;
    int has_g = 0, has_obstacle = 0;
    PyObject *single_link = Py_None;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O!nndii|O", kwlist, &PyDict_Type, &arrays, &n, &n_joints, &dt_s,
                                     &world_kind, &joints, &single_link)) {
        return NULL;
    }
    if (n < 1 || n_joints < 1 || world_kind < WORLD_PYTHON || world_kind > WORLD_SINGLE_LINK || joints < 0 ||
        joints > JOINTS_SHARED || !(dt_s > 0.0)) {
        PyErr_SetString(PyExc_ValueError, "_physics_core: bad sizes, world kind, joint layout or dt_s");
        return NULL;
    }
    if (world_kind == WORLD_SINGLE_LINK &&
        !PyArg_ParseTuple(single_link, "dppddddd", &g, &has_g, &has_obstacle, &obstacle, &side, &k, &cc, &v_s)) {
        return NULL;
    }
    Core *c = (Core *)type->tp_alloc(type, 0);
    if (c == NULL) {
        return NULL;
    }
    c->n = n;
    c->n_joints = n_joints;
    c->dt_s = dt_s;
    c->world_kind = world_kind;
    c->joints = joints;
    c->gravity_amplitude_n_m = g;
    c->has_gravity = has_g;
    c->has_obstacle = has_obstacle;
    c->obstacle_rad = obstacle;
    c->side = side;
    c->k_n_m_per_rad = k;
    c->c_n_m_s_per_rad = cc;
    c->v_s_rad_s = v_s;
    c->views = PyMem_Calloc(N_FIELDS, sizeof(Py_buffer));
    c->i_drive = PyMem_Calloc(2 * (size_t)n, sizeof(double));
    if (c->views == NULL || c->i_drive == NULL) {
        Py_DECREF(c);
        return PyErr_NoMemory();
    }
    c->b_servo = c->i_drive + n;
    for (int i = 0; i < N_FIELDS; i++) {
        if ((FIELDS[i].worlds & (1 << world_kind)) && bind(c, arrays, &FIELDS[i]) < 0) {
            Py_DECREF(c);
            return NULL;
        }
    }
    for (Py_ssize_t s = 0; s < n; s++) {
        if (c->joint[s] < 0 || c->joint[s] >= n_joints) {
            PyErr_SetString(PyExc_ValueError, "_physics_core: a joint index is out of range");
            Py_DECREF(c);
            return NULL;
        }
    }
    return (PyObject *)c;
}

/* ---- the step ------------------------------------------------------------------------------ */
/* np.minimum(np.maximum(x, lo), hi): edge.clip_small, and np.clip on finite values. */
static inline double clip(double x, double lo, double hi) {
    double m = x < lo ? lo : x;
    return m > hi ? hi : m;
}

static inline double sign(double x) { return x > 0.0 ? 1.0 : x < 0.0 ? -1.0 : x; } /* np.sign */

static inline int in_position(int64_t mode) { /* OperatingMode.controls_position */
    return mode == MODE_POSITION || mode == MODE_EXT || mode == MODE_CBP;
}

static inline int voltage_mode(int64_t mode) { /* _update_masks: _voltage_mode */
    return mode == MODE_POSITION || mode == MODE_EXT || mode == MODE_VELOCITY || mode == MODE_PWM;
}

/* BusPhysics._step_profile (physics.py:417) for servo s: the velocity-based trapezoidal profile. */
static void step_profile(Core *c, Py_ssize_t s, double dt) {
    double pv = c->profile_ticks_s[s], acc = c->profile_acc_ticks_s2[s];
    double goal = c->goal_ticks[s], traj = c->traj_ticks[s], tv = c->traj_vel[s];
    double d = goal - traj;
    double v_stop = acc > 0.0 ? sqrt(2.0 * acc * fabs(d)) : INFINITY;
    double v_des = sign(d) * (pv < v_stop ? pv : v_stop);
    double dv = acc > 0.0 ? clip(v_des - tv, -acc * dt, acc * dt) : v_des - tv;
    double v = tv + dv;
    double nxt = traj + v * dt;
    int overshoot = (goal - nxt) * d <= 0.0; /* reached (or passed) the goal this step */
    int moving = pv > 0.0 && !overshoot;
    c->traj_ticks[s] = moving ? nxt : goal;
    c->traj_vel[s] = moving ? v : 0.0;
}

/* BusPhysics._step_numpy (physics.py:457-507) up to world.step, servo by servo; fills _torque_n_m and
 * _damping_n_m_s_per_rad. The masks of _update_masks (physics.py:399) come from edge.mode. */
static void before_world(Core *c) {
    const double dt = c->dt_s;
    const int64_t *flags = c->mode_flags;
    if (c->joints != JOINTS_IDENTITY) {
        memset(c->torque_n_m, 0, (size_t)c->n_joints * sizeof(double));
        memset(c->damping_n_m_s_per_rad, 0, (size_t)c->n_joints * sizeof(double));
    }
    for (Py_ssize_t s = 0; s < c->n; s++) {
        const int64_t j = c->joint[s], mode = c->e_mode[s]; /* edge.mode: the mode of the masks */
        const double dir = c->direction[s], rpt = c->rpt[s], i_stall = c->i_stall[s];
        const double y = dir * c->q[j] - c->turn_rad[s]; /* rad, servo frame, multi-turn */
        const double w = dir * c->dq[j];
        /* goals (physics.py:464-474): the profile, then Position mode's goal within the present turn */
        if (flags[ANY_PROFILE]) {
            step_profile(c, s, dt);
        } else {
            c->traj_ticks[s] = c->goal_ticks[s];
        }
        double goal_ticks = c->traj_ticks[s];
        if (flags[ANY_POS3] && mode == MODE_POSITION) {
            double turns = floor((2048.0 + y / rpt) / 4096.0);
            goal_ticks = goal_ticks + 4096.0 * turns;
        }
        c->e_goal_position_rad[s] = (goal_ticks - 2048.0) * rpt;
        c->e_goal_current_a[s] = c->goal_current_a[s];

        /* EdgeController.step (edge.py:167-202): derivative on the measurement, unfiltered, implicit */
        const double goal_current = c->e_goal_current_a[s], current_limit = c->e_current_limit_a[s];
        const double error = c->e_goal_position_rad[s] - y;
        const double derivative = (c->prev_position[s] - y) / dt;
        c->derivative[s] = derivative;
        c->prev_error[s] = error;
        c->prev_position[s] = y;
        double limit = current_limit;
        if (mode == MODE_CBP) { /* Goal Current is the limit, the IGBT gate */
            double g = fabs(goal_current);
            limit = g < current_limit ? g : current_limit;
        }
        const double pid = c->kp[s] * error + c->kd[s] * derivative + c->integral[s];
        double u_position = clip(pid, -limit, limit);
        const int position = in_position(mode);
        const int unsaturated = fabs(pid) < limit; /* conditional anti-windup */
        c->integral[s] = position ? c->integral[s] + (unsaturated ? c->ki[s] * error * dt : 0.0) : 0.0;
        const int linear = position && unsaturated; /* -Kd dq goes to the world's implicit damping */
        c->e_damping[s] = linear ? c->kd[s] : 0.0;
        if (linear) {
            u_position = pid - c->kd[s] * derivative;
        }
        const double u_current = clip(goal_current, -current_limit, current_limit);
        c->u_a[s] = position ? u_position : mode == MODE_CURRENT ? u_current : 0.0;
        double u = c->u_a[s];

        /* velocity mode (physics.py:476-479): PI on the velocity, its output a voltage (a current at stall) */
        if (flags[ANY_VEL]) {
            const double err = c->goal_velocity[s] - w;
            const int vel = mode == MODE_VELOCITY;
            c->vel_integral[s] = vel && c->torque_on[s] ? c->vel_integral[s] + c->kvi[s] * err * dt : 0.0;
            if (vel) {
                u = clip(c->kvp[s] * err + c->vel_integral[s], -c->full[s], c->full[s]);
            }
        }
        /* DC motor (physics.py:480-492): i = I_stall (v - w / w_0), |v| <= PWM Limit; current-driven
         * modes: u within what the supply drives against the back-EMF */
        const double emf = w / c->w0[s];
        const double lim = c->pwm_limit[s];
        double v_cmd = u / i_stall;
        if (flags[ANY_PWM] && mode == MODE_PWM) {
            v_cmd = c->goal_pwm[s];
        }
        const double i_volt = i_stall * clip(v_cmd, -lim, lim);
        const double i_cur = clip(u, i_stall * (-lim - emf), i_stall * (lim - emf));
        const double on = c->torque_on[s] ? 1.0 : 0.0;
        const double i_drive = (voltage_mode(mode) ? i_volt : i_cur) * on;
        const double b_servo = (c->e_damping[s] + c->emf_a_s_per_rad[s]) * on;
        c->i_drive[s] = i_drive;
        c->b_servo[s] = b_servo;
        /* joint torque = direction * torque constant * current, the speed-linear part as damping
         * (physics.py:493-506: identity, unique or shared joints) */
        const double torque = dir * c->kt[s] * i_drive, damping = c->kt[s] * b_servo;
        if (c->joints == JOINTS_SHARED) { /* np.add.at */
            c->torque_n_m[j] += torque;
            c->damping_n_m_s_per_rad[j] += damping;
        } else {
            c->torque_n_m[j] = torque;
            c->damping_n_m_s_per_rad[j] = damping;
        }
    }
}

/* LinkPlant.step (plant.py:34) under LinkWorld.step: motor plus external torque, damping implicit. */
static void step_link_world(Core *c) {
    const double dt = c->dt_s;
    for (Py_ssize_t i = 0; i < c->n_joints; i++) {
        const double tau = c->torque_n_m[i] + c->external_n_m[i];
        const double d = c->viscous_n_m_s_per_rad[i] + c->damping_n_m_s_per_rad[i];
        const double j = c->inertia_kg_m2[i];
        c->dq[i] = (c->dq[i] + dt * tau / j) / (1.0 + dt * d / j);
        c->q[i] = c->q[i] + dt * c->dq[i];
    }
}

/* SingleLinkWorld.step (single_link.py:119) with Hand.spring (hand.py:75): friction, gravity, the
 * obstacle. */
static void step_single_link_world(Core *c, int hand_active) {
    const double dt = c->dt_s;
    for (Py_ssize_t i = 0; i < c->n_joints; i++) {
        const double q = c->q[i], v = c->dq[i], j = c->inertia_kg_m2[i];
        double ext = c->external_n_m[i], extra = c->damping_n_m_s_per_rad[i];
        if (hand_active) { /* Hand.spring: clip(K (q_hold - q), +-tau_max), explicit; D implicit */
            double spring = clip(c->hand_k[i] * (c->hold_q_rad[i] - q), -c->hand_max_n_m[i], c->hand_max_n_m[i]);
            c->hand_spring_n_m[i] = spring;
            ext = ext + spring;
            extra = extra + c->hand_d[i];
        }
        double tau = c->torque_n_m[i] + ext;
        if (c->has_gravity) {
            tau -= c->gravity_amplitude_n_m * cos(q);
        }
        double b = c->viscous_n_m_s_per_rad[i] + extra;
        if (c->coulomb_n_m[i] > 0.0) { /* coefficient from the predicted end-of-step speed (world.py) */
            const double predicted = v + dt * c->ddq_last[i];
            const double speed = predicted * v > 0.0 ? fabs(predicted) : 0.0;
            b += c->coulomb_n_m[i] / (c->v_s_rad_s > speed ? c->v_s_rad_s : speed);
        }
        double v_new = (v + dt * tau / j) / (1.0 + dt * b / j);
        double torque = 0.0;
        if (c->has_obstacle) {
            const double side = c->side, pen = side * (q - c->obstacle_rad);
            if (pen > 0.0) { /* linearly implicit spring-damper: -k (pen + dt dq+) - c dq+ */
                const double spring = -side * c->k_n_m_per_rad * pen;
                const double coeff = c->k_n_m_per_rad * dt + c->c_n_m_s_per_rad;
                const double v_contact = (v + dt * (tau + spring) / j) / (1.0 + dt * (b + coeff) / j);
                const double pushing_torque = spring - coeff * v_contact;
                if (side * pushing_torque < 0.0) { /* a penalty contact only pushes */
                    v_new = v_contact;
                    torque = pushing_torque;
                }
            }
        }
        c->contact_n_m[i] = torque;
        c->ddq_last[i] = (v_new - v) / dt;
        c->dq[i] = v_new;
        c->q[i] = q + dt * v_new;
    }
}

/* BusPhysics._step_numpy after world.step (physics.py:508-514) and _protect (physics.py:516) up to
 * its _latch_candidates: 1 if a servo is a candidate for a latch or the watchdog (_over, _wd, or a
 * temperature above 60 C), else 0. */
static int after_world(Core *c, double t_s) {
    const double dt = c->dt_s;
    int candidate = 0;
    for (Py_ssize_t s = 0; s < c->n; s++) {
        const double dir = c->direction[s], i_stall = c->i_stall[s];
        const double on = c->torque_on[s] ? 1.0 : 0.0;
        const double w_new = dir * c->dq[c->joint[s]];
        const double i = c->i_drive[s] - c->b_servo[s] * w_new; /* Present Current at the end-of-step speed */
        c->current_a[s] = i;
        c->voltage[s] = (i / i_stall + w_new / c->w0[s]) * on;
        /* overload integrator and first-order thermal model */
        const double frac = fabs(i) / i_stall;
        const double down = c->overload_s[s] - dt;
        c->overload_s[s] = frac > OVERLOAD_FRACTION ? c->overload_s[s] + dt : (down < 0.0 ? 0.0 : down);
        const double target = AMBIENT_C + THERMAL_RISE_AT_STALL_C * frac * frac;
        c->temperature_c[s] += (target - c->temperature_c[s]) * (dt / THERMAL_TAU_S);
        /* Bus Watchdog: no instruction for longer than its period */
        c->wd[s] = c->watchdog_s[s] > 0.0 && c->torque_on[s] && !c->watchdog_tripped[s] &&
                   t_s - c->last_comm_s[s] > c->watchdog_s[s];
        c->over[s] = c->overload_s[s] > OVERLOAD_TRIP_S;
        candidate |= c->wd[s] | c->over[s] | (c->temperature_c[s] > 60.0);
    }
    return candidate;
}

/* ---- present values (BusPhysics._present) ------------------------------------------------- */
/* numpy's float remainder (np.mod): the sign of the divisor. */
static double np_mod(double a, double b) {
    double m = fmod(a, b);
    if (m != 0.0) {
        if ((b < 0.0) != (m < 0.0)) {
            m += b;
        }
    } else {
        m = copysign(0.0, b);
    }
    return m;
}

#define INT16_MAX_D 32767.0
#define INT32_MAX_D 2147483647.0

/* A register's raw value from a rounded one: within a 4-byte register, NaN as 0 (no register
 * holds a NaN, and an infinity or a NaN must not reach the cast). */
static int64_t raw(double x) { return isnan(x) ? 0 : (int64_t)clip(x, -INT32_MAX_D, INT32_MAX_D); }

static void present(Core *c) {
    Py_ssize_t n = c->n;
    int64_t *out = c->present_raw;
    for (Py_ssize_t s = 0; s < n; s++) {
        int64_t j = c->joint[s];
        int64_t mode = c->mode[s];
        double actual = 2048.0 + (c->direction[s] * c->q[j] - c->turn_rad[s]) / c->rpt[s];
        if (mode == MODE_POSITION) {
            actual = np_mod(actual, 4096.0);
        }
        double cur = c->measures[s] ? nearbyint(clip(c->current_a[s] / c->cur_unit[s], -INT16_MAX_D, INT16_MAX_D))
                                    : nearbyint(clip(c->current_a[s] / c->i_stall[s] * 1000.0, -1000.0, 1000.0));
        int pos_like = mode == MODE_POSITION || mode == MODE_EXT || mode == MODE_CBP;
        int in_pos = c->torque_on[s] && fabs(c->goal_ticks[s] - actual) < 20.0 && pos_like;
        int ongoing = c->torque_on[s] && c->traj_ticks[s] != c->goal_ticks[s];
        out[P_POS * n + s] = raw(clip(nearbyint(actual + c->homing_ticks[s]), -INT32_MAX_D, INT32_MAX_D));
        out[P_VEL * n + s] = raw(clip(nearbyint(c->direction[s] * c->dq[j] / c->vel_unit[s]), -INT32_MAX_D, INT32_MAX_D));
        out[P_CUR * n + s] = raw(cur);
        out[P_PWM * n + s] = raw(nearbyint(clip(c->voltage[s], -1.0, 1.0) * 885.0));
        out[P_STATUS * n + s] = (int64_t)in_pos | ((int64_t)ongoing << 1);
        out[P_PTRAJ * n + s] = raw(clip(nearbyint(c->traj_ticks[s] + c->homing_ticks[s]), -INT32_MAX_D, INT32_MAX_D));
        out[P_VOLT * n + s] = raw(nearbyint(c->supply_v[s] * 10.0));
        out[P_TEMP * n + s] = raw(nearbyint(c->temperature_c[s]));
        out[P_VTRAJ * n + s] =
            raw(clip(nearbyint(c->traj_vel[s] * c->rpt[s] / c->vel_unit[s]), -INT32_MAX_D, INT32_MAX_D));
    }
}

static PyObject *core_present(Core *c, PyObject *Py_UNUSED(ignored)) {
    present(c);
    Py_RETURN_NONE;
}

static PyObject *core_before_world(Core *c, PyObject *Py_UNUSED(ignored)) {
    before_world(c);
    Py_RETURN_NONE;
}

static PyObject *core_after_world(Core *c, PyObject *arg) {
    double t_s = PyFloat_AsDouble(arg);
    if (t_s == -1.0 && PyErr_Occurred()) {
        return NULL;
    }
    return PyBool_FromLong(after_world(c, t_s));
}

static PyObject *core_step(Core *c, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "step(t_s, hand_active) takes 2 arguments");
        return NULL;
    }
    double t_s = PyFloat_AsDouble(args[0]);
    if (t_s == -1.0 && PyErr_Occurred()) {
        return NULL;
    }
    int hand_active = PyObject_IsTrue(args[1]);
    if (hand_active < 0) {
        return NULL;
    }
    if (c->world_kind == WORLD_PYTHON) {
        PyErr_SetString(PyExc_RuntimeError, "step(): this world steps in Python; call before_world/after_world");
        return NULL;
    }
    before_world(c);
    if (c->world_kind == WORLD_LINK) {
        step_link_world(c);
    } else {
        step_single_link_world(c, hand_active);
    }
    return PyBool_FromLong(after_world(c, t_s));
}

/* steps(n, t_s, dt_s, hand_active) -> (steps run, t_s after them, candidate): up to n whole steps with the
 * world in C, t_s advanced by dt_s each (as BusPhysics.step adds it); it stops after a step that
 * flags a latch candidate, which Python decides before the next step. */
static PyObject *core_steps(Core *c, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "steps(n, t_s, dt_s, hand_active) takes 4 arguments");
        return NULL;
    }
    Py_ssize_t n = PyLong_AsSsize_t(args[0]);
    if (n == -1 && PyErr_Occurred()) {
        return NULL;
    }
    double t_s = PyFloat_AsDouble(args[1]);
    if (t_s == -1.0 && PyErr_Occurred()) {
        return NULL;
    }
    double dt_s = PyFloat_AsDouble(args[2]);
    if (dt_s == -1.0 && PyErr_Occurred()) {
        return NULL;
    }
    int hand_active = PyObject_IsTrue(args[3]);
    if (hand_active < 0) {
        return NULL;
    }
    if (c->world_kind == WORLD_PYTHON) {
        PyErr_SetString(PyExc_RuntimeError, "steps(): this world steps in Python; call before_world/after_world");
        return NULL;
    }
    Py_ssize_t done = 0;
    int candidate = 0;
    while (done < n && !candidate) {
        t_s = t_s + dt_s;
        before_world(c);
        if (c->world_kind == WORLD_LINK) {
            step_link_world(c);
        } else {
            step_single_link_world(c, hand_active);
        }
        candidate = after_world(c, t_s);
        done++;
    }
    return Py_BuildValue("(ndO)", done, t_s, candidate ? Py_True : Py_False);
}

static PyMethodDef core_methods[] = {
    {"steps", (PyCFunction)(void (*)(void))core_steps, METH_FASTCALL,
     "steps(n, t_s, dt_s, hand_active) -> (steps run, t_s, candidate): up to n steps, stopping after a "
     "latch candidate."},
    {"step", (PyCFunction)(void (*)(void))core_step, METH_FASTCALL,
     "step(t_s, hand_active) -> bool: a whole step with the world in C; True: a latch candidate."},
    {"present", (PyCFunction)core_present, METH_NOARGS,
     "Fill _present_raw (9 rows of n: position, velocity, current, PWM, moving status, position and "
     "velocity trajectory, voltage, temperature) as BusPhysics._present computes them."},
    {"before_world", (PyCFunction)core_before_world, METH_NOARGS,
     "The step up to world.step: fills the torque and damping arrays."},
    {"after_world", (PyCFunction)core_after_world, METH_O,
     "after_world(t_s) -> bool: currents, voltages, protection; True: a latch candidate."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "agents.sim._physics_core.BusCore",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "BusCore(arrays, n, n_joints, dt_s, world_kind, joints, single_link=None): BusPhysics's "
              "arrays bound once, stepped in place.",
    .tp_new = core_new,
    .tp_dealloc = (destructor)core_dealloc,
    .tp_methods = core_methods,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_physics_core", "The compiled core of agents.sim.physics.BusPhysics.step.", -1, NULL,
};

PyMODINIT_FUNC PyInit__physics_core(void) {
    if (PyType_Ready(&CoreType) < 0) {
        return NULL;
    }
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) {
        return NULL;
    }
    PyObject *keys = PyTuple_New(N_FIELDS);
    if (keys == NULL) {
        Py_DECREF(m);
        return NULL;
    }
    for (int i = 0; i < N_FIELDS; i++) {
        PyTuple_SET_ITEM(keys, i, PyUnicode_FromString(FIELDS[i].key));
    }
    Py_INCREF(&CoreType);
    if (PyModule_AddObject(m, "BusCore", (PyObject *)&CoreType) < 0 || PyModule_AddObject(m, "FIELDS", keys) < 0 ||
        PyModule_AddIntConstant(m, "WORLD_PYTHON", WORLD_PYTHON) < 0 ||
        PyModule_AddIntConstant(m, "WORLD_LINK", WORLD_LINK) < 0 ||
        PyModule_AddIntConstant(m, "WORLD_SINGLE_LINK", WORLD_SINGLE_LINK) < 0 ||
        PyModule_AddIntConstant(m, "JOINTS_IDENTITY", JOINTS_IDENTITY) < 0 ||
        PyModule_AddIntConstant(m, "JOINTS_UNIQUE", JOINTS_UNIQUE) < 0 ||
        PyModule_AddIntConstant(m, "JOINTS_SHARED", JOINTS_SHARED) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
