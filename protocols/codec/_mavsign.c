/* MAVLink 2 signatures of many frames in one call: for each i, the first 6 bytes of
 * SHA-256(key + buf[starts[i] : starts[i] + lengths[i]]) -- what protocols.codec.signing computes
 * with hashlib one frame at a time (MAVLink 2 signing: key, then the frame from its magic byte
 * through the link id and the timestamp).
 *
 * Only the loop is here: the hash is OpenSSL's (the libcrypto hashlib uses, which picks the CPU's
 * SHA extensions). Its SHA256_Init / _Update / _Final, deprecated since OpenSSL 3.0 in favour of EVP
 * but in every 3.x: the state with the key absorbed is made once per batch and copied (a plain
 * struct) per frame, ~145 ns per frame; EVP (one context re-initialised per frame) took ~250 ns,
 * hashlib ~0.7-1 us (Python calls, and OpenSSL 3.0 fetching the digest for every new hash). Where
 * an OpenSSL without them fails this build, the install goes on without the module. protocols.codec.signing_batch falls back to hashlib when this module
 * was not built (no C compiler or OpenSSL headers at install), with the same bytes;
 * tests/test_mavsign.py compares the two and hashlib on arbitrary input.
 *
 * signatures(key: bytes, buf: buffer, starts: int64 buffer, lengths: int64 buffer) -> bytes (6 n)
 * The GIL is released while hashing (the buffers are held).
 */
#define PY_SSIZE_T_CLEAN
#define OPENSSL_SUPPRESS_DEPRECATED
#include <Python.h>
#include <stdint.h>
#include <string.h>
#include <openssl/crypto.h>
#include <openssl/sha.h>

#define SIG_BYTES 6

static int int64_view(Py_buffer *v, const char *name, Py_ssize_t *n) {
    if (v->len % 8 != 0) {
        PyErr_Format(PyExc_ValueError, "%s: %zd bytes is not a whole number of int64", name, v->len);
        return -1;
    }
    *n = v->len / 8;
    return 0;
}

static PyObject *signatures(PyObject *self, PyObject *args) {
    Py_buffer key, buf, st, ln;
    if (!PyArg_ParseTuple(args, "y*y*y*y*", &key, &buf, &st, &ln))
        return NULL;
    PyObject *out = NULL;
    Py_ssize_t n = 0, nl = 0;
    if (int64_view(&st, "starts", &n) < 0 || int64_view(&ln, "lengths", &nl) < 0)
        goto done;
    if (n != nl) {
        PyErr_Format(PyExc_ValueError, "starts has %zd values, lengths %zd", n, nl);
        goto done;
    }
    const int64_t *s = (const int64_t *)st.buf, *l = (const int64_t *)ln.buf;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (s[i] < 0 || l[i] < 0 || s[i] > (int64_t)buf.len || l[i] > (int64_t)buf.len - s[i]) {
            PyErr_Format(PyExc_ValueError, "frame %zd: bytes %lld .. %lld are outside the %zd-byte buffer",
                         i, (long long)s[i], (long long)s[i] + (long long)l[i], buf.len);
            goto done;
        }
    }
    out = PyBytes_FromStringAndSize(NULL, n * SIG_BYTES);
    if (out == NULL)
        goto done;
    unsigned char *o = (unsigned char *)PyBytes_AS_STRING(out);
    const unsigned char *b = (const unsigned char *)buf.buf;
    int ok = 1;
    Py_BEGIN_ALLOW_THREADS
    SHA256_CTX keyed, c;
    unsigned char md[SHA256_DIGEST_LENGTH];
    ok = SHA256_Init(&keyed) && SHA256_Update(&keyed, key.buf, (size_t)key.len);
    for (Py_ssize_t i = 0; ok && i < n; i++) {
        c = keyed;
        ok = SHA256_Update(&c, b + s[i], (size_t)l[i]) && SHA256_Final(md, &c);
        if (ok)
            memcpy(o + i * SIG_BYTES, md, SIG_BYTES);
    }
    OPENSSL_cleanse(&keyed, sizeof keyed);
    OPENSSL_cleanse(&c, sizeof c);
    Py_END_ALLOW_THREADS
    if (!ok) {
        Py_CLEAR(out);
        PyErr_SetString(PyExc_RuntimeError, "OpenSSL SHA-256 failed");
    }
done:
    PyBuffer_Release(&key);
    PyBuffer_Release(&buf);
    PyBuffer_Release(&st);
    PyBuffer_Release(&ln);
    return out;
}

static PyMethodDef methods[] = {
    {"signatures", signatures, METH_VARARGS,
     "signatures(key, buf, starts, lengths) -> bytes: the first 6 bytes of SHA-256(key + "
     "buf[starts[i]:starts[i] + lengths[i]]) for each i, concatenated (starts, lengths: int64)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_mavsign", NULL, -1, methods};

PyMODINIT_FUNC PyInit__mavsign(void) {
    return PyModule_Create(&module);
}
