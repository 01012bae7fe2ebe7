cmake_minimum_required(VERSION 3.18)
project(magicvo_cl VERSION 0.4.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
add_compile_options(-Wall -Wextra)
# The layers are linked into the shared library of the public API too.
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
include(GNUInstallDirs)

find_package(OpenCL REQUIRED)
find_package(CLBlast REQUIRED)
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(CLI11 REQUIRED)
find_package(fmt REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C CXX)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs videoio)
find_package(yaml-cpp REQUIRED)
# The host GEMM backend for CPU devices: Debian's OpenBLAS (its cblas.h is in a per-variant folder).
find_package(PkgConfig REQUIRED)
pkg_check_modules(OPENBLAS REQUIRED IMPORTED_TARGET openblas)
# Data-parallel training across processes (lib/dist): Debian's Open MPI. Without it the build is
# the same, and training is single-process.
find_package(MPI COMPONENTS C)
option(MAGICVO_WITH_MPI "Data-parallel training over MPI (needs libopenmpi-dev)" ${MPI_C_FOUND})
if(MAGICVO_WITH_MPI AND NOT MPI_C_FOUND)
  message(FATAL_ERROR "MAGICVO_WITH_MPI is ON but no MPI was found: apt-get install libopenmpi-dev openmpi-bin")
endif()

# --- OpenCL kernels: every kernels/*.cl is embedded into the library, so the program runs from any
# directory. The generated file is rebuilt whenever a .cl file changes.
file(GLOB MAGICVO_KERNEL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/kernels/*.cl)
set(MAGICVO_EMBEDDED_KERNELS ${CMAKE_CURRENT_BINARY_DIR}/generated/embedded_kernels.cpp)
string(REPLACE ";" "|" MAGICVO_KERNEL_SOURCE_LIST "${MAGICVO_KERNEL_SOURCES}")
add_custom_command(
  OUTPUT ${MAGICVO_EMBEDDED_KERNELS}
  COMMAND ${CMAKE_COMMAND} -DOUTPUT=${MAGICVO_EMBEDDED_KERNELS} "-DSOURCES=${MAGICVO_KERNEL_SOURCE_LIST}"
          -P ${CMAKE_CURRENT_SOURCE_DIR}/cmake/EmbedKernels.cmake
  DEPENDS ${MAGICVO_KERNEL_SOURCES} ${CMAKE_CURRENT_SOURCE_DIR}/cmake/EmbedKernels.cmake
  COMMENT "Embedding OpenCL kernels" VERBATIM)

# --- The library, in three layers, bottom to top: lib/ (runtime, tensors, GEMM, layers, model,
# optimizers, files, metrics, ranks), datasets/ (KITTI layout, rendering, loaders), trainers/
# (configuration, training, evaluation). Each layer's target has only its own folder and the layers
# below on its include path, so an upward include (lib/ including datasets/..., datasets/ including
# trainers/...) does not compile. lib/ is included as "core/...", "layers/..."; the upper layers by
# their folder's name ("datasets/kitti.hpp"), through an include root in the build tree that holds
# nothing but a link to that one folder (the repository root would expose every layer).
set(MAGICVO_LAYER_INCLUDE_ROOT ${CMAKE_CURRENT_BINARY_DIR}/layer_include)
function(magicvo_layer_include_root layer)
  file(MAKE_DIRECTORY ${MAGICVO_LAYER_INCLUDE_ROOT}/${layer})
  file(CREATE_LINK ${CMAKE_CURRENT_SOURCE_DIR}/${layer} ${MAGICVO_LAYER_INCLUDE_ROOT}/${layer}/${layer} SYMBOLIC)
endfunction()
magicvo_layer_include_root(datasets)
magicvo_layer_include_root(trainers)

file(GLOB_RECURSE MAGICVO_LIB_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/lib/*.cpp)
add_library(magicvo_lib STATIC ${MAGICVO_LIB_SOURCES} ${MAGICVO_EMBEDDED_KERNELS})
# host_skinny.cpp's 64-byte vectors never cross a call that is not inlined: GCC's note that passing
# them changes the ABI without AVX-512 does not apply.
set_source_files_properties(lib/blas/host_skinny.cpp PROPERTIES COMPILE_OPTIONS -Wno-psabi)
target_include_directories(magicvo_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/lib)
target_compile_definitions(magicvo_lib PUBLIC CL_HPP_TARGET_OPENCL_VERSION=120 CL_HPP_MINIMUM_OPENCL_VERSION=120
                           CL_HPP_ENABLE_EXCEPTIONS CL_TARGET_OPENCL_VERSION=120)
target_include_directories(magicvo_lib PRIVATE ${HDF5_INCLUDE_DIRS})
target_link_libraries(magicvo_lib PUBLIC OpenCL::OpenCL clblast Eigen3::Eigen fmt::fmt ${OpenCV_LIBS}
                      PRIVATE ${HDF5_LIBRARIES} PkgConfig::OPENBLAS)
configure_file(cmake/build_options.hpp.in ${CMAKE_CURRENT_BINARY_DIR}/generated/build_options.hpp)
target_include_directories(magicvo_lib PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)
if(MAGICVO_WITH_MPI)
  target_link_libraries(magicvo_lib PRIVATE MPI::MPI_C)
endif()
message(STATUS "MagicVO: data-parallel training over MPI: ${MAGICVO_WITH_MPI}")

file(GLOB_RECURSE MAGICVO_DATASETS_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/datasets/*.cpp)
add_library(magicvo_datasets STATIC ${MAGICVO_DATASETS_SOURCES})
target_include_directories(magicvo_datasets PUBLIC ${MAGICVO_LAYER_INCLUDE_ROOT}/datasets)
target_link_libraries(magicvo_datasets PUBLIC magicvo_lib PRIVATE yaml-cpp)

file(GLOB MAGICVO_TRAINERS_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/trainers/*.cpp)
add_library(magicvo_trainers STATIC ${MAGICVO_TRAINERS_SOURCES})
target_include_directories(magicvo_trainers PUBLIC ${MAGICVO_LAYER_INCLUDE_ROOT}/trainers)
target_link_libraries(magicvo_trainers PUBLIC magicvo_datasets PRIVATE yaml-cpp)

# Their symbols stay inside the shared library below: only the public API is exported.
# The heavy headers most sources include are compiled once, in lib/, and reused by the layers above
# (two cores build the tree, the ASan tree too, in every CI run).
option(MAGICVO_PRECOMPILED_HEADERS "precompile the common heavy headers" ON)
foreach(layer magicvo_lib magicvo_datasets magicvo_trainers)
  set_target_properties(${layer} PROPERTIES CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
  if(MAGICVO_PRECOMPILED_HEADERS)
    if(layer STREQUAL magicvo_lib)
      target_precompile_headers(magicvo_lib PRIVATE <vector> <string> <memory> <functional> <map> <fmt/format.h>
                                <Eigen/Core> <Eigen/Geometry> <opencv2/core.hpp> "${CMAKE_CURRENT_SOURCE_DIR}/lib/runtime/opencl.hpp")
    else()
      target_precompile_headers(${layer} REUSE_FROM magicvo_lib)
    endif()
  endif()
endforeach()

# --- The installable library: the public API (include/magicvo/magicvo.hpp) over the core, as
# libmagicvo.so, exported as MagicVO::magicvo.
file(GLOB MAGICVO_API_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/api/*.cpp)
add_library(magicvo_api SHARED ${MAGICVO_API_SOURCES})
set_target_properties(magicvo_api PROPERTIES OUTPUT_NAME magicvo EXPORT_NAME magicvo VERSION ${PROJECT_VERSION}
                      SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR}
                      CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
target_compile_definitions(magicvo_api PRIVATE MAGICVO_VERSION="${PROJECT_VERSION}")
target_include_directories(magicvo_api PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
                           $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(magicvo_api PUBLIC cxx_std_17)
target_link_libraries(magicvo_api PRIVATE magicvo_trainers)
target_link_options(magicvo_api PRIVATE "LINKER:--version-script=${CMAKE_CURRENT_SOURCE_DIR}/cmake/magicvo_api.map")
set_property(TARGET magicvo_api APPEND PROPERTY LINK_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cmake/magicvo_api.map)

# --- The command-line program.
file(GLOB_RECURSE MAGICVO_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/trainers/cli/*.cpp)
add_executable(magicvo ${MAGICVO_CLI_SOURCES})
target_link_libraries(magicvo PRIVATE magicvo_trainers CLI11::CLI11)
# The shipped files some options default to (configs, the PyTorch baseline script): from the source
# tree for the program in this build folder, from P/share/magicvo once installed
# (trainers/cli/shipped_files.hpp).
file(RELATIVE_PATH MAGICVO_SHIPPED_FROM_BIN /prefix/${CMAKE_INSTALL_BINDIR} /prefix/${CMAKE_INSTALL_DATADIR}/magicvo)
target_compile_definitions(magicvo PRIVATE MAGICVO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                           MAGICVO_BUILD_DIR="${CMAKE_CURRENT_BINARY_DIR}"
                                           MAGICVO_SHIPPED_FROM_BIN="${MAGICVO_SHIPPED_FROM_BIN}")

# --- Install: cmake --install build --prefix P puts the command in P/bin, the library and its
# CMake package (find_package(MagicVO)) and pkg-config file in P/lib, the header in
# P/include/magicvo, the configurations and the Python scripts in P/share/magicvo.
install(TARGETS magicvo RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(TARGETS magicvo_api EXPORT MagicVOTargets LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(FILES include/magicvo/magicvo.hpp DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/magicvo)
install(DIRECTORY configs/ DESTINATION ${CMAKE_INSTALL_DATADIR}/magicvo/configs)
# The Python scripts: the PyTorch baseline `bench step` runs, the FlowNet conversion, export to and
# import from PyTorch (with their shared output helper).
file(GLOB MAGICVO_PYTHON_SCRIPTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/scripts/*.py)
install(PROGRAMS ${MAGICVO_PYTHON_SCRIPTS} DESTINATION ${CMAKE_INSTALL_DATADIR}/magicvo/scripts)
set(MAGICVO_PACKAGE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/MagicVO)
install(EXPORT MagicVOTargets NAMESPACE MagicVO:: DESTINATION ${MAGICVO_PACKAGE_DIR})
include(CMakePackageConfigHelpers)
configure_package_config_file(cmake/MagicVOConfig.cmake.in ${CMAKE_CURRENT_BINARY_DIR}/MagicVOConfig.cmake
                              INSTALL_DESTINATION ${MAGICVO_PACKAGE_DIR})
# 0.x: a minor version is a different API.
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/MagicVOConfigVersion.cmake
                                 COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/MagicVOConfig.cmake ${CMAKE_CURRENT_BINARY_DIR}/MagicVOConfigVersion.cmake
        DESTINATION ${MAGICVO_PACKAGE_DIR})
# The pkg-config file finds the prefix from its own place, so the install can be moved.
file(RELATIVE_PATH MAGICVO_PC_TO_PREFIX "/${CMAKE_INSTALL_LIBDIR}/pkgconfig" "/")
configure_file(cmake/magicvo.pc.in ${CMAKE_CURRENT_BINARY_DIR}/magicvo.pc @ONLY)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/magicvo.pc DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)

# --- The Python package (python/): `pip install .` builds it (pyproject.toml); in this tree it is
# built with -DMAGICVO_PYTHON=<a Python with nanobind> (scripts/setup.sh gives .venv-python's).
set(MAGICVO_PYTHON "" CACHE FILEPATH "the Python interpreter to build the package magicvo for (empty: none)")
if(MAGICVO_PYTHON OR SKBUILD)
  if(MAGICVO_PYTHON)
    set(Python_EXECUTABLE ${MAGICVO_PYTHON})
  endif()
  add_subdirectory(python)
endif()

option(MAGICVO_BUILD_TESTS "Build the GoogleTest suites" ON)
if(MAGICVO_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
