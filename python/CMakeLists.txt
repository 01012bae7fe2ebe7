# The Python package (python/magicvo): its extension magicvo._core (python/src) over the library's
# layers, statically, so the package needs only the system's shared libraries (OpenCL, CLBlast,
# OpenCV, HDF5, OpenBLAS, yaml-cpp). nanobind, not pybind11: NumPy arrays in and out without a
# copy (nb::ndarray), type stubs generated from the bindings (nanobind.stubgen), and a small
# module that imports fast. Built by `pip install .` (scikit-build-core: pyproject.toml) and, with
# MAGICVO_PYTHON=<interpreter>, in the build tree, where build/python holds the importable package
# that the pytest suite runs (scripts/test.sh).
find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir OUTPUT_STRIP_TRAILING_WHITESPACE
                OUTPUT_VARIABLE nanobind_ROOT RESULT_VARIABLE nanobind_missing)
if(nanobind_missing)
  message(FATAL_ERROR "${Python_EXECUTABLE} has no nanobind (pip install nanobind; scripts/setup.sh makes .venv-python)")
endif()
find_package(nanobind CONFIG REQUIRED)

set(MAGICVO_PYTHON_PACKAGE ${CMAKE_BINARY_DIR}/python/magicvo)
nanobind_add_module(_core NB_STATIC src/core_module.cpp)
target_link_libraries(_core PRIVATE magicvo_trainers)
set_target_properties(_core PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${MAGICVO_PYTHON_PACKAGE})

# The package's Python files beside the extension, so that build/python imports as installed.
file(GLOB MAGICVO_PYTHON_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/magicvo/*)
set(MAGICVO_PYTHON_COPIES)
foreach(source ${MAGICVO_PYTHON_FILES})
  get_filename_component(name ${source} NAME)
  add_custom_command(OUTPUT ${MAGICVO_PYTHON_PACKAGE}/${name} COMMAND ${CMAKE_COMMAND} -E copy ${source} ${MAGICVO_PYTHON_PACKAGE}/${name}
                     DEPENDS ${source} VERBATIM)
  list(APPEND MAGICVO_PYTHON_COPIES ${MAGICVO_PYTHON_PACKAGE}/${name})
endforeach()
add_custom_target(magicvo_python_files ALL DEPENDS ${MAGICVO_PYTHON_COPIES})

nanobind_add_stub(_core_stub MODULE magicvo._core OUTPUT ${MAGICVO_PYTHON_PACKAGE}/_core.pyi
                  PYTHON_PATH ${CMAKE_BINARY_DIR}/python DEPENDS _core magicvo_python_files)

install(TARGETS _core LIBRARY DESTINATION magicvo COMPONENT python EXCLUDE_FROM_ALL)
install(FILES ${MAGICVO_PYTHON_PACKAGE}/_core.pyi DESTINATION magicvo COMPONENT python EXCLUDE_FROM_ALL)
