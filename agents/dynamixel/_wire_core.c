/*
 * The Protocol 2.0 CRC-16 in C: the one per-byte loop left on the agent's and the emulator's
 * hot path (agents/dynamixel/crc.py is the reference and the fallback; the two give the same
 * value for every input, tests/test_dynamixel_crc.py).
 *
 * crc16(data, crc=0) -> int
 *   data: any bytes-like object (bytes, bytearray, memoryview), or a sequence of ints in
 *         0..255 (dynamixel-sdk builds its packets as lists of ints).
 *   crc:  the CRC so far (0 for a fresh packet), so a packet can be checked in pieces.
 *
 * encode_goals(values, gain, bias, lo, hi, wire, first, stride, size) -> None
 *   One goal register of every joint into the bus's wire buffer (agents/dynamixel/goal_codec.py
 *   is the reference and the fallback): for a finite value, round(clamp(value * gain + bias,
 *   lo, hi)) half to even, stored little-endian in `size` bytes at wire[first + k * stride]; a
 *   value that is not finite leaves the joint's bytes (its previous goal) as they are.
 *
 * Plain C on the CPython API; built by pip through setup.py, optional like the physics core.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>

static uint16_t crc_table[256];

static void make_table(void) {
    for (int i = 0; i < 256; i++) {
        uint16_t crc = (uint16_t)(i << 8);
        for (int bit = 0; bit < 8; bit++) {
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x8005) : (uint16_t)(crc << 1);
        }
        crc_table[i] = crc;
    }
}

static inline uint16_t crc_step(uint16_t crc, uint8_t byte) {
    return (uint16_t)((crc << 8) ^ crc_table[((crc >> 8) ^ byte) & 0xFF]);
}

static PyObject *crc_of_sequence(PyObject *data, uint16_t crc) {
    PyObject *seq = PySequence_Fast(data, "crc16: data must be bytes-like or a sequence of ints");
    if (seq == NULL) {
        return NULL;
    }
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (Py_ssize_t i = 0; i < n; i++) {
        long b = PyLong_AsLong(items[i]);
        if (b == -1 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return NULL;
        }
        /* The reference masks each step with & 0xFF; masking the byte here is the same. */
        crc = crc_step(crc, (uint8_t)(b & 0xFF));
    }
    Py_DECREF(seq);
    return PyLong_FromLong(crc);
}

static PyObject *crc16(PyObject *self, PyObject *args) {
    PyObject *data;
    unsigned long start = 0;
    if (!PyArg_ParseTuple(args, "O|k:crc16", &data, &start)) {
        return NULL;
    }
    uint16_t crc = (uint16_t)(start & 0xFFFF);
    if (!PyObject_CheckBuffer(data)) {
        return crc_of_sequence(data, crc);
    }
    Py_buffer view;
    if (PyObject_GetBuffer(data, &view, PyBUF_SIMPLE) != 0) {
        return NULL;
    }
    const uint8_t *bytes = (const uint8_t *)view.buf;
    for (Py_ssize_t i = 0; i < view.len; i++) {
        crc = crc_step(crc, bytes[i]);
    }
    PyBuffer_Release(&view);
    return PyLong_FromLong(crc);
}

/* A contiguous 1-D float64 array of n items (the joints of a bus). */
static int doubles(PyObject *obj, Py_buffer *view, Py_ssize_t n, const char *what) {
    if (PyObject_GetBuffer(obj, view, PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0) {
        return -1;
    }
    const char *fmt = view->format;
    if (fmt[0] == '<' || fmt[0] == '=' || fmt[0] == '@') {
        fmt++;
    }
    if (fmt[0] != 'd' || fmt[1] != '\0' || view->ndim != 1 || (n >= 0 && view->shape[0] != n)) {
        PyErr_Format(PyExc_ValueError, "encode_goals: %s must be a 1-D float64 array of %zd items", what,
                     n >= 0 ? n : view->shape[0]);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static PyObject *encode_goals(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "encode_goals(values, gain, bias, lo, hi, wire, first, stride, size)");
        return NULL;
    }
    Py_ssize_t first = PyLong_AsSsize_t(args[6]), stride = PyLong_AsSsize_t(args[7]);
    Py_ssize_t size = PyLong_AsSsize_t(args[8]);
    if (PyErr_Occurred()) {
        return NULL;
    }
    if (size != 1 && size != 2 && size != 4) {
        PyErr_SetString(PyExc_ValueError, "encode_goals: size must be 1, 2 or 4 bytes");
        return NULL;
    }
    static const char *names[] = {"values", "gain", "bias", "lo", "hi"};
    Py_buffer views[5];
    int got = 0;
    Py_ssize_t n = -1;
    static const int order[] = {1, 2, 3, 4, 0}; /* the codec's arrays fix n; then the values */
    Py_buffer taken[5];
    for (; got < 5; got++) {
        int i = order[got];
        if (doubles(args[i], &taken[got], n, names[i]) < 0) {
            break;
        }
        views[i] = taken[got];
        n = taken[got].shape[0];
    }
    Py_buffer wire;
    int have_wire = 0;
    PyObject *result = NULL;
    if (got == 5) {
        if (PyObject_GetBuffer(args[5], &wire, PyBUF_WRITABLE) == 0) {
            have_wire = 1;
            if (n > 0 && (first < 0 || stride < 0 || first + (n - 1) * stride + size > wire.len)) {
                PyErr_SetString(PyExc_ValueError, "encode_goals: the registers do not fit in the wire buffer");
            } else {
                const double *v = views[0].buf, *gain = views[1].buf, *bias = views[2].buf;
                const double *lo = views[3].buf, *hi = views[4].buf;
                uint8_t *out = wire.buf;
                for (Py_ssize_t k = 0; k < n; k++) {
                    if (!isfinite(v[k])) {
                        continue; /* keep the previous goal */
                    }
                    double x = v[k] * gain[k] + bias[k];
                    x = x < lo[k] ? lo[k] : x; /* np.maximum, then np.minimum: as the reference */
                    x = x > hi[k] ? hi[k] : x;
                    uint64_t raw = (uint64_t)(int64_t)nearbyint(x);
                    uint8_t *dst = out + first + k * stride;
                    for (Py_ssize_t b = 0; b < size; b++) {
                        dst[b] = (uint8_t)(raw >> (8 * b));
                    }
                }
                result = Py_None;
                Py_INCREF(result);
            }
        }
    }
    if (have_wire) {
        PyBuffer_Release(&wire);
    }
    for (int i = 0; i < got; i++) {
        PyBuffer_Release(&taken[i]);
    }
    return result;
}

static PyMethodDef methods[] = {
    {"crc16", crc16, METH_VARARGS, "crc16(data, crc=0) -> int: the Protocol 2.0 CRC-16 (polynomial 0x8005)."},
    {"encode_goals", (PyCFunction)(void (*)(void))encode_goals, METH_FASTCALL,
     "encode_goals(values, gain, bias, lo, hi, wire, first, stride, size): one goal register of every "
     "joint into the wire buffer (non-finite values keep their bytes)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_wire_core", "The Protocol 2.0 CRC-16 and the goal encoding in C.", -1, methods,
};

PyMODINIT_FUNC PyInit__wire_core(void) {
    make_table();
    return PyModule_Create(&module);
}
