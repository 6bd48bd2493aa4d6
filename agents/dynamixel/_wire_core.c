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
 * Plain C on the CPython API; built by pip through setup.py, optional like the physics core.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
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

static PyMethodDef methods[] = {
    {"crc16", crc16, METH_VARARGS, "crc16(data, crc=0) -> int: the Protocol 2.0 CRC-16 (polynomial 0x8005)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_wire_core", "The Protocol 2.0 CRC-16 in C.", -1, methods,
};

PyMODINIT_FUNC PyInit__wire_core(void) {
    make_table();
    return PyModule_Create(&module);
}
