/* rnql_envs._core: the avoidance step of RobotEnv in C, for many environments per call.
 *
 * A Core holds one AvoidanceEnv's constants and episode state: its pose, step count, range
 * fractions, repulsive potential and turn fraction, and (optionally) the stall rule's last
 * window + 1 positions. advance(cores, actions, obs, rewards, flags) takes one step of each core,
 * computing exactly what AvoidanceEnv._advance computes, operation for operation in IEEE double
 * (built with -ffp-contract=off, never -ffast-math): the same libm sin/cos, the same remainder,
 * the same Chipmunk calls (cpSpaceSegmentQueryFirst, cpBodySetPosition/Angle, cpSpaceShapeQuery)
 * through pymunk's own functions, whose addresses bind() receives from pymunk's cffi module.
 * rnql_envs/_fast.py builds the cores from environments and hands their state back;
 * docs/performance.md ("Greedy evaluation path") has the figures, tests/test_fast_core.py the
 * comparisons with the Python step.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define MAX_RAYS 64
#define MAX_ACTIONS 64

typedef struct { double x, y; } cpVect;
typedef struct { uintptr_t group; unsigned int categories; unsigned int mask; } cpShapeFilter;
typedef struct { void *shape; cpVect point; cpVect normal; double alpha; } cpSegmentQueryInfo;
typedef void *(*seg_first_fn)(void *, cpVect, cpVect, double, cpShapeFilter, cpSegmentQueryInfo *);
typedef unsigned char (*shape_query_fn)(void *, void *, void *, void *);
typedef void (*set_pos_fn)(void *, cpVect);
typedef void (*set_angle_fn)(void *, double);

static seg_first_fn seg_first = NULL;
static shape_query_fn shape_query = NULL;
static set_pos_fn set_pos = NULL;
static set_angle_fn set_angle = NULL;

/* flags of advance(), one byte per core */
#define F_TERMINATED 1   /* a collision: the episode terminated */
#define F_TRUNCATED 2    /* the env's own max_episode_steps */
#define F_STALLED 4      /* the stall rule holds */
#define F_STALL_NEAR 8   /* the displacement is within 1e-9 of the threshold: Python decides */

typedef struct {
    PyObject_HEAD
    PyObject *keep;
    void *space, *body, *shape;
    cpShapeFilter filter;
    int n_rays;
    double ray_ux[MAX_RAYS], ray_uy[MAX_RAYS], ray_off[MAX_RAYS];
    double reach, radius, width, height, dt;
    int n_actions;
    double act_v[MAX_ACTIONS], act_w[MAX_ACTIONS], act_tf[MAX_ACTIONS];
    double gain, d0, inv_d0, forward_reward;
    int difference;
    long long max_steps; /* < 0: none */
    /* episode state */
    double x, y, theta, potential, turn_fraction, total_reward;
    long long steps;
    double fractions[MAX_RAYS];
    /* stall rule: a ring of window + 1 positions */
    int window;
    double min_disp;
    double *ring_x, *ring_y;
    int ring_len, ring_head;
} Core;

static void Core_dealloc(Core *self) {
    Py_XDECREF(self->keep);
    PyMem_Free(self->ring_x);
    PyMem_Free(self->ring_y);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int read_pointer(PyObject *obj, void **out, const char *name) {
    unsigned long long v = PyLong_AsUnsignedLongLong(obj);
    if (PyErr_Occurred()) return -1;
    if (v == 0) { PyErr_Format(PyExc_ValueError, "Core: %s is a null pointer", name); return -1; }
    *out = (void *)(uintptr_t)v;
    return 0;
}

static int read_triples(PyObject *seq, int max, double *a, double *b, double *c, const char *name) {
    PyObject *fast = PySequence_Fast(seq, name);
    if (!fast) return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
    if (n < 1 || n > max) {
        PyErr_Format(PyExc_ValueError, "Core: %s must hold 1 to %d entries, got %zd", name, max, n);
        Py_DECREF(fast); return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        double u, v, w;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(fast, i), "ddd", &u, &v, &w)) { Py_DECREF(fast); return -1; }
        a[i] = u; b[i] = v; c[i] = w;
    }
    Py_DECREF(fast);
    return (int)n;
}

static int Core_init(Core *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"keep", "space", "body", "shape", "filter", "rays", "reach", "radius", "width", "height",
                             "dt", "actions", "gain", "influence_distance", "forward_reward", "difference",
                             "max_episode_steps", NULL};
    PyObject *keep, *space, *body, *shape, *rays, *actions;
    unsigned long long group; unsigned int categories, mask;
    int difference;
    long long max_steps;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOO(KII)OdddddOdddpL", kwlist, &keep, &space, &body, &shape,
                                     &group, &categories, &mask, &rays, &self->reach, &self->radius, &self->width,
                                     &self->height, &self->dt, &actions, &self->gain, &self->d0,
                                     &self->forward_reward, &difference, &max_steps))
        return -1;
    if (read_pointer(space, &self->space, "space") || read_pointer(body, &self->body, "body") ||
        read_pointer(shape, &self->shape, "shape"))
        return -1;
    self->filter.group = (uintptr_t)group;
    self->filter.categories = categories;
    self->filter.mask = mask;
    if ((self->n_rays = read_triples(rays, MAX_RAYS, self->ray_ux, self->ray_uy, self->ray_off, "rays")) < 0) return -1;
    if ((self->n_actions = read_triples(actions, MAX_ACTIONS, self->act_v, self->act_w, self->act_tf, "actions")) < 0)
        return -1;
    self->inv_d0 = 1.0 / self->d0;
    self->difference = difference;
    self->max_steps = max_steps;
    Py_INCREF(keep);
    Py_XSETREF(self->keep, keep);
    for (int i = 0; i < self->n_rays; i++) self->fractions[i] = 1.0;
    return 0;
}

static PyObject *Core_load(Core *self, PyObject *args) {
    PyObject *fractions;
    double x, y, theta, potential, turn_fraction, total_reward = 0.0;
    long long steps;
    if (!PyArg_ParseTuple(args, "dddLOdd|d", &x, &y, &theta, &steps, &fractions, &potential, &turn_fraction,
                          &total_reward))
        return NULL;
    PyObject *fast = PySequence_Fast(fractions, "fractions");
    if (!fast) return NULL;
    if (PySequence_Fast_GET_SIZE(fast) != self->n_rays) {
        PyErr_Format(PyExc_ValueError, "Core.load: %d fractions expected, got %zd", self->n_rays,
                     PySequence_Fast_GET_SIZE(fast));
        Py_DECREF(fast); return NULL;
    }
    double f[MAX_RAYS];
    for (int i = 0; i < self->n_rays; i++) {
        f[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast, i));
        if (f[i] == -1.0 && PyErr_Occurred()) { Py_DECREF(fast); return NULL; }
    }
    Py_DECREF(fast);
    memcpy(self->fractions, f, sizeof(double) * self->n_rays);
    self->x = x; self->y = y; self->theta = theta; self->steps = steps;
    self->potential = potential; self->turn_fraction = turn_fraction;
    self->total_reward = total_reward;
    self->ring_len = 0; self->ring_head = 0;
    Py_RETURN_NONE;
}

static PyObject *Core_state(Core *self, PyObject *noargs) {
    PyObject *f = PyList_New(self->n_rays);
    if (!f) return NULL;
    for (int i = 0; i < self->n_rays; i++) {
        PyObject *v = PyFloat_FromDouble(self->fractions[i]);
        if (!v) { Py_DECREF(f); return NULL; }
        PyList_SET_ITEM(f, i, v);
    }
    return Py_BuildValue("dddLNddd", self->x, self->y, self->theta, self->steps, f, self->potential,
                         self->turn_fraction, self->total_reward);
}

static PyObject *Core_reduce(Core *self, PyObject *noargs) {
    /* pickled as its env (pickled with it) and its state: rnql_envs._fast._rebuild_core makes the
       env's core again, since the Chipmunk pointers differ after unpickling */
    PyObject *fast = PyImport_ImportModule("rnql_envs._fast");
    if (!fast) return NULL;
    PyObject *rebuild = PyObject_GetAttrString(fast, "_rebuild_core");
    Py_DECREF(fast);
    if (!rebuild) return NULL;
    PyObject *state = Core_state(self, NULL);
    if (!state) { Py_DECREF(rebuild); return NULL; }
    return Py_BuildValue("N(ONid)", rebuild, self->keep ? self->keep : Py_None, state, self->window, self->min_disp);
}

static PyObject *Core_set_stall(Core *self, PyObject *args) {
    int window; double min_disp;
    if (!PyArg_ParseTuple(args, "id", &window, &min_disp)) return NULL;
    if (window < 0) { PyErr_SetString(PyExc_ValueError, "Core.set_stall: window must be >= 0"); return NULL; }
    PyMem_Free(self->ring_x); PyMem_Free(self->ring_y);
    self->ring_x = self->ring_y = NULL;
    if (window > 0) {
        self->ring_x = PyMem_Malloc(sizeof(double) * (window + 1));
        self->ring_y = PyMem_Malloc(sizeof(double) * (window + 1));
        if (!self->ring_x || !self->ring_y) return PyErr_NoMemory();
    }
    self->window = window; self->min_disp = min_disp;
    self->ring_len = 0; self->ring_head = 0;
    Py_RETURN_NONE;
}

static PyObject *Core_stall_ends(Core *self, PyObject *noargs) {
    /* the oldest and newest positions of the stall window: (x0, y0, x1, y1) */
    if (self->window <= 0 || self->ring_len <= self->window) {
        PyErr_SetString(PyExc_RuntimeError, "Core.stall_ends: the stall window is not full");
        return NULL;
    }
    int n = self->window + 1;
    int newest = (self->ring_head + n - 1) % n, oldest = self->ring_head;
    return Py_BuildValue("dddd", self->ring_x[oldest], self->ring_y[oldest], self->ring_x[newest], self->ring_y[newest]);
}

/* the Python remainder(angle, tau) of wrap_angle, then (-pi, pi] */
static inline double wrap_angle(double a) {
    double w = remainder(a, 2.0 * M_PI);
    return w == -M_PI ? M_PI : w;
}

/* one step of one core; returns its flags, writes its observation row and reward */
static unsigned char core_step(Core *c, long long action, char *obs, int obs_size, double *reward) {
    double v = c->act_v[action], omega = c->act_w[action];
    c->turn_fraction = c->act_tf[action];
    double x = c->x, y = c->y, theta = c->theta;
    double dt = c->dt, dtheta = omega * dt, nx, ny, nt;
    if (fabs(dtheta) < 1e-9) {
        nx = x + v * dt * cos(theta);
        ny = y + v * dt * sin(theta);
        nt = theta;
    } else {
        double radius = v / omega, new_theta = theta + dtheta;
        nx = x + radius * (sin(new_theta) - sin(theta));
        ny = y - radius * (cos(new_theta) - cos(theta));
        nt = wrap_angle(new_theta);
    }
    c->x = nx; c->y = ny; c->theta = nt;
    c->steps += 1;
    int collided;
    if (!(0.0 < nx && nx < c->width && 0.0 < ny && ny < c->height)) {
        collided = 1;
    } else {
        cpVect p = {nx, ny};
        set_pos(c->body, p);
        set_angle(c->body, nt);
        collided = shape_query(c->space, c->shape, NULL, NULL) != 0;
    }
    double cs = cos(nt), sn = sin(nt), reach = c->reach;
    cpSegmentQueryInfo info;
    for (int i = 0; i < c->n_rays; i++) {
        double ux = c->ray_ux[i], uy = c->ray_uy[i], off = c->ray_off[i];
        double dx = cs * ux - sn * uy;
        double dy = sn * ux + cs * uy;
        double ox = nx + off * dx, oy = ny + off * dy;
        cpVect a = {ox, oy}, b = {ox + reach * dx, oy + reach * dy};
        void *hit = seg_first(c->space, a, b, c->radius, c->filter, &info);
        c->fractions[i] = hit == NULL ? 1.0 : info.alpha;
    }
    double before = c->potential;
    if (c->gain > 0) {
        double total = 0.0;
        for (int i = 0; i < c->n_rays; i++) {
            double d = c->fractions[i] * reach;
            if (d < c->d0) {
                double diff = 1.0 / (1e-3 > d ? 1e-3 : d) - c->inv_d0;
                total += diff * diff;
            }
        }
        c->potential = 0.5 * c->gain * total;
    }
    if (collided) {
        *reward = -1.0;
    } else {
        double ahead = c->forward_reward * (1.0 - c->turn_fraction), r;
        if (c->difference) {
            r = ahead + before - c->potential;
        } else {
            double p = 1.0 < c->potential ? 1.0 : c->potential;
            r = ahead - p;
        }
        r = r < 1.0 ? r : 1.0;
        *reward = r > -1.0 ? r : -1.0;
    }
    c->total_reward += *reward;
    if (obs_size == 4) {
        float *o = (float *)obs;
        for (int i = 0; i < c->n_rays; i++) o[i] = (float)c->fractions[i];
    } else {
        double *o = (double *)obs;
        for (int i = 0; i < c->n_rays; i++) o[i] = (double)(float)c->fractions[i];
    }
    unsigned char flags = 0;
    if (collided) return F_TERMINATED;
    if (c->max_steps >= 0 && c->steps >= c->max_steps) flags |= F_TRUNCATED;
    if (c->window > 0) {
        int n = c->window + 1;
        c->ring_x[c->ring_head] = nx; c->ring_y[c->ring_head] = ny;
        c->ring_head = (c->ring_head + 1) % n;
        if (c->ring_len < n) c->ring_len++;
        if (c->ring_len == n) {
            int newest = (c->ring_head + n - 1) % n, oldest = c->ring_head;
            double ddx = c->ring_x[newest] - c->ring_x[oldest], ddy = c->ring_y[newest] - c->ring_y[oldest];
            double h = sqrt(ddx * ddx + ddy * ddy), m = c->min_disp;
            if (h < m * (1.0 - 1e-9)) flags |= F_STALLED;
            else if (h <= m * (1.0 + 1e-9)) flags |= F_STALL_NEAR;
        }
    }
    return flags;
}

static PyTypeObject CoreType;

static int get_buffer(PyObject *obj, Py_buffer *view, const char *name, int writable) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "advance: %s must be a C-contiguous%s numpy array", name,
                     writable ? " writable" : "");
        return -1;
    }
    return 0;
}

static PyObject *advance(PyObject *module, PyObject *args) {
    PyObject *cores, *a_obj, *o_obj, *r_obj, *f_obj;
    if (!PyArg_ParseTuple(args, "OOOOO", &cores, &a_obj, &o_obj, &r_obj, &f_obj)) return NULL;
    if (seg_first == NULL) { PyErr_SetString(PyExc_RuntimeError, "advance: bind() was not called"); return NULL; }
    PyObject *fast = PySequence_Fast(cores, "advance: cores must be a sequence of Core");
    if (!fast) return NULL;
    Py_ssize_t m = PySequence_Fast_GET_SIZE(fast);
    Py_buffer A = {0}, O = {0}, R = {0}, F = {0};
    PyObject *result = NULL;
    if (get_buffer(a_obj, &A, "actions", 0) || get_buffer(o_obj, &O, "obs", 1) ||
        get_buffer(r_obj, &R, "rewards", 1) || get_buffer(f_obj, &F, "flags", 1))
        goto done;
    if (A.itemsize != 8 || (A.format[0] != 'l' && A.format[0] != 'q') || A.len != 8 * m) {
        PyErr_Format(PyExc_ValueError, "advance: actions must be int64 of shape (%zd,)", m); goto done;
    }
    if (R.itemsize != 8 || R.format[0] != 'd' || R.len != 8 * m) {
        PyErr_Format(PyExc_ValueError, "advance: rewards must be float64 of shape (%zd,)", m); goto done;
    }
    if (F.itemsize != 1 || F.len != m) {
        PyErr_Format(PyExc_ValueError, "advance: flags must be uint8 of shape (%zd,)", m); goto done;
    }
    if (!((O.itemsize == 4 && O.format[0] == 'f') || (O.itemsize == 8 && O.format[0] == 'd'))) {
        PyErr_SetString(PyExc_ValueError, "advance: obs must be float32 or float64"); goto done;
    }
    Py_ssize_t row = m ? O.len / m : 0;
    for (Py_ssize_t i = 0; i < m; i++) {  /* check everything before any core moves */
        PyObject *c = PySequence_Fast_GET_ITEM(fast, i);
        if (Py_TYPE(c) != &CoreType) { PyErr_Format(PyExc_TypeError, "advance: cores[%zd] is not a Core", i); goto done; }
        Core *core = (Core *)c;
        long long a = ((long long *)A.buf)[i];
        if (a < 0 || a >= core->n_actions) {
            PyErr_Format(PyExc_ValueError, "advance: action %lld of core %zd is not in [0, %d)", a, i, core->n_actions);
            goto done;
        }
        if (row != (Py_ssize_t)O.itemsize * core->n_rays || O.len != row * m) {
            PyErr_Format(PyExc_ValueError, "advance: obs must have shape (%zd, %d)", m, core->n_rays); goto done;
        }
    }
    unsigned char *flags = (unsigned char *)F.buf;
    long ended = 0;
    for (Py_ssize_t i = 0; i < m; i++) {
        Core *core = (Core *)PySequence_Fast_GET_ITEM(fast, i);
        flags[i] = core_step(core, ((long long *)A.buf)[i], (char *)O.buf + i * row, (int)O.itemsize,
                             (double *)R.buf + i);
        ended += flags[i] != 0;
    }
    result = PyLong_FromLong(ended);  /* the cores with any flag set */
done:
    if (A.obj) PyBuffer_Release(&A);
    if (O.obj) PyBuffer_Release(&O);
    if (R.obj) PyBuffer_Release(&R);
    if (F.obj) PyBuffer_Release(&F);
    Py_DECREF(fast);
    return result;
}

static PyObject *bind(PyObject *module, PyObject *args) {
    PyObject *a, *b, *c, *d;
    void *pa, *pb, *pc, *pd;
    if (!PyArg_ParseTuple(args, "OOOO", &a, &b, &c, &d)) return NULL;
    if (read_pointer(a, &pa, "cpSpaceSegmentQueryFirst") || read_pointer(b, &pb, "cpSpaceShapeQuery") ||
        read_pointer(c, &pc, "cpBodySetPosition") || read_pointer(d, &pd, "cpBodySetAngle"))
        return NULL;
    seg_first = (seg_first_fn)pa; shape_query = (shape_query_fn)pb;
    set_pos = (set_pos_fn)pc; set_angle = (set_angle_fn)pd;
    Py_RETURN_NONE;
}

static PyMethodDef Core_methods[] = {
    {"load", (PyCFunction)Core_load, METH_VARARGS,
     "load(x, y, theta, steps, fractions, potential, turn_fraction, total_reward=0.0)"},
    {"__reduce__", (PyCFunction)Core_reduce, METH_NOARGS, "pickle support: the env and the state"},
    {"state", (PyCFunction)Core_state, METH_NOARGS, "(x, y, theta, steps, fractions, potential, turn_fraction, total_reward)"},
    {"set_stall", (PyCFunction)Core_set_stall, METH_VARARGS, "set_stall(window, min_displacement); window 0: none"},
    {"stall_ends", (PyCFunction)Core_stall_ends, METH_NOARGS, "(x0, y0, x1, y1) of the full stall window"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "rnql_envs._core.Core",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "One AvoidanceEnv's constants and episode state (rnql_envs._fast builds it).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Core_init,
    .tp_dealloc = (destructor)Core_dealloc,
    .tp_methods = Core_methods,
};

static PyMethodDef module_methods[] = {
    {"advance", advance, METH_VARARGS,
     "advance(cores, actions int64 (m,), obs float32/float64 (m, n), rewards float64 (m,), flags uint8 (m,))"},
    {"bind", bind, METH_VARARGS, "bind(segment_query_first, shape_query, body_set_position, body_set_angle): addresses"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "rnql_envs._core",
                                       "The avoidance step in C (see rnql_envs._fast).", -1, module_methods};

PyMODINIT_FUNC PyInit__core(void) {
    if (PyType_Ready(&CoreType) < 0) return NULL;
    PyObject *m = PyModule_Create(&moduledef);
    if (!m) return NULL;
    Py_INCREF(&CoreType);
    if (PyModule_AddObject(m, "Core", (PyObject *)&CoreType) < 0) { Py_DECREF(&CoreType); Py_DECREF(m); return NULL; }
    PyModule_AddIntConstant(m, "TERMINATED", F_TERMINATED);
    PyModule_AddIntConstant(m, "TRUNCATED", F_TRUNCATED);
    PyModule_AddIntConstant(m, "STALLED", F_STALLED);
    PyModule_AddIntConstant(m, "STALL_NEAR", F_STALL_NEAR);
    return m;
}
