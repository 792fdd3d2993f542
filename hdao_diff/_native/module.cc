// A trivial Python extension module around the library, so that installs (editable ones
// included) find it by module name; Python then loads it through ctypes (hdao_diff._native).
#define PY_SSIZE_T_CLEAN
#include <Python.h>

static struct PyModuleDef hdao_lib_module = {PyModuleDef_HEAD_INIT,
                                             "_lib",
                                             "The native HDAO kernel; used through ctypes.",
                                             -1,
                                             nullptr,
                                             nullptr,
                                             nullptr,
                                             nullptr,
                                             nullptr};

PyMODINIT_FUNC PyInit__lib(void) { return PyModule_Create(&hdao_lib_module); }
