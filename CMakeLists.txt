# Builds hdao_diff/_native/_lib (a Python extension module, loaded through ctypes): the native
# HDAO kernel. scikit-build-core runs this during `pip install` (editable installs included).
#
# - Every hdao_diff/_native/*.cc is compiled. The kernel (kernel_*.cc) is compiled once per
#   instruction set (baseline x86-64, AVX2+FMA, AVX-512) into its own namespace; api.cc picks
#   one at run time.
#   Never -march=native; no -ffast-math; -ffp-contract=off, so every copy gives the same bits.
# - ffi.cc (the XLA FFI handlers of the JAX binding) needs the XLA FFI headers that jaxlib ships
#   (<jaxlib>/include). jaxlib is a build requirement (pyproject.toml), so the ordinary install
#   always has them; if they cannot be found (a build outside pip), ffi.cc is skipped with a
#   warning and the JAX binding reports that the native kernel has no FFI handlers.
cmake_minimum_required(VERSION 3.18)
project(hdao_native LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python REQUIRED COMPONENTS Interpreter Development.Module)

set(NATIVE_DIR ${CMAKE_CURRENT_SOURCE_DIR}/hdao_diff/_native)
file(GLOB NATIVE_SOURCES CONFIGURE_DEPENDS ${NATIVE_DIR}/*.cc)
file(GLOB KERNEL_SOURCES CONFIGURE_DEPENDS ${NATIVE_DIR}/kernel_*.cc)
list(REMOVE_ITEM NATIVE_SOURCES ${KERNEL_SOURCES} ${NATIVE_DIR}/ffi.cc)

# Value-preserving flags only: errno and FP traps are never used by the kernel.
set(HDAO_FLAGS -O3 -ffp-contract=off -fno-math-errno -fno-trapping-math)

# HDAO_SANITIZE=ON: an ASan + UBSan build for `make sanitize` (a NumPy-only host loads it
# through HDAO_NATIVE_LIB with libasan preloaded); no XLA FFI handlers.
option(HDAO_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
if(HDAO_SANITIZE)
  set(HDAO_SANITIZE_FLAGS -fsanitize=address,undefined -fno-sanitize-recover=undefined
      -fno-omit-frame-pointer -g)
  list(APPEND HDAO_FLAGS ${HDAO_SANITIZE_FLAGS})
endif()

set(HDAO_ISA_OBJECTS)
set(HDAO_X86 OFF)
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64|amd64")
  set(HDAO_X86 ON)
  set(HDAO_ISAS baseline avx2 avx512)
  set(HDAO_ISA_FLAGS_baseline "")
  set(HDAO_ISA_FLAGS_avx2 -mavx2 -mfma)
  set(HDAO_ISA_FLAGS_avx512 -mavx512f -mavx512dq -mavx512vl -mavx512bw -mavx2 -mfma
      -mprefer-vector-width=512)
else()
  set(HDAO_ISAS baseline)
  set(HDAO_ISA_FLAGS_baseline "")
endif()

foreach(isa ${HDAO_ISAS})
  add_library(hdao_kernel_${isa} OBJECT ${KERNEL_SOURCES})
  target_compile_definitions(hdao_kernel_${isa} PRIVATE HDAO_ISA_NS=${isa})
  target_compile_options(hdao_kernel_${isa} PRIVATE ${HDAO_FLAGS} ${HDAO_ISA_FLAGS_${isa}})
  list(APPEND HDAO_ISA_OBJECTS $<TARGET_OBJECTS:hdao_kernel_${isa}>)
endforeach()

python_add_library(_lib MODULE WITH_SOABI ${NATIVE_SOURCES} ${HDAO_ISA_OBJECTS})
target_compile_options(_lib PRIVATE ${HDAO_FLAGS})
if(HDAO_X86)
  target_compile_definitions(_lib PRIVATE HDAO_HAVE_X86_COPIES)
endif()
find_package(Threads REQUIRED)
target_link_libraries(_lib PRIVATE Threads::Threads)
if(HDAO_SANITIZE)
  target_link_options(_lib PRIVATE ${HDAO_SANITIZE_FLAGS})
endif()

# The XLA FFI handlers, when their headers are at hand.
if(EXISTS ${NATIVE_DIR}/ffi.cc AND NOT HDAO_SANITIZE)
  execute_process(
    COMMAND ${Python_EXECUTABLE} -c
      "import importlib.util, os; s = importlib.util.find_spec('jaxlib'); print(os.path.join(s.submodule_search_locations[0], 'include') if s else '')"
    OUTPUT_VARIABLE JAXLIB_INCLUDE OUTPUT_STRIP_TRAILING_WHITESPACE)
  if(JAXLIB_INCLUDE AND EXISTS ${JAXLIB_INCLUDE}/xla/ffi/api/ffi.h)
    message(STATUS "hdao: XLA FFI handlers built against ${JAXLIB_INCLUDE}")
    target_sources(_lib PRIVATE ${NATIVE_DIR}/ffi.cc)
    target_include_directories(_lib PRIVATE ${JAXLIB_INCLUDE})
    target_compile_definitions(_lib PRIVATE HDAO_HAVE_FFI)
  else()
    message(WARNING "hdao: jaxlib's XLA FFI headers not found; ffi.cc skipped (no JAX FFI "
                    "handlers in this build). Install jaxlib in the build environment.")
  endif()
endif()

install(TARGETS _lib LIBRARY DESTINATION hdao_diff/_native)
