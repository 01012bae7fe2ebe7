find_package(GTest REQUIRED)
include(GoogleTest)

# What only the tests use, kept out of the library: the host reference layers in double precision,
# the device under test and the helpers (support/).
file(GLOB MAGICVO_TEST_SUPPORT_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/support/*.cpp)
add_library(magicvo_test_support STATIC ${MAGICVO_TEST_SUPPORT_SOURCES})
target_include_directories(magicvo_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_link_libraries(magicvo_test_support PUBLIC magicvo_trainers GTest::gtest)

# The write-failing shim (LD_PRELOAD) that the output tests put under the commands.
add_library(magicvo_fail_writes SHARED support/fail_writes.c)
target_link_libraries(magicvo_fail_writes PRIVATE ${CMAKE_DL_LIBS})

file(GLOB MAGICVO_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
add_executable(magicvo_tests ${MAGICVO_TEST_SOURCES})
target_link_libraries(magicvo_tests PRIVATE magicvo_test_support GTest::gtest_main)
if(MAGICVO_PRECOMPILED_HEADERS)
  target_precompile_headers(magicvo_tests PRIVATE <gtest/gtest.h> <vector> <string> <filesystem> <fmt/format.h>
                            <Eigen/Core> <opencv2/core.hpp> "${PROJECT_SOURCE_DIR}/lib/runtime/opencl.hpp")
endif()
# Tests that run the command-line program find it here; shared/ (beside the project) is optional.
target_compile_definitions(magicvo_tests PRIVATE MAGICVO_CLI_PATH="$<TARGET_FILE:magicvo>"
                           MAGICVO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                           MAGICVO_FAIL_WRITES_SHIM="$<TARGET_FILE:magicvo_fail_writes>"
                           MAGICVO_SHARED_DIR="${PROJECT_SOURCE_DIR}/../shared"
                           MAGICVO_MPIEXEC="$<$<BOOL:${MAGICVO_WITH_MPI}>:${MPIEXEC_EXECUTABLE}>"
                           # The install test: cmake --install this build, and build a program against it.
                           MAGICVO_CMAKE="${CMAKE_COMMAND}" MAGICVO_BUILD_DIR="${CMAKE_BINARY_DIR}"
                           MAGICVO_PROJECT_VERSION="${PROJECT_VERSION}" MAGICVO_CXX_COMPILER="${CMAKE_CXX_COMPILER}" MAGICVO_CXX_FLAGS="${CMAKE_CXX_FLAGS}"
                           MAGICVO_EXE_LINKER_FLAGS="${CMAKE_EXE_LINKER_FLAGS}")
# The install test installs the shared library of the API too.
add_dependencies(magicvo_tests magicvo_api)
add_dependencies(magicvo_tests magicvo magicvo_fail_writes)
# One process per test keeps a failing case from hiding the rest; the device is opened per process.
# A user's `magicvo tune` file does not reach the tests: they run with the devices' defaults
# (the tuning tests write files of their own).
gtest_discover_tests(magicvo_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900
                     ENVIRONMENT "MAGICVO_GEMM_TUNING_FILE=${CMAKE_CURRENT_BINARY_DIR}/no-gemm-tuning.json")
# The longest tests start first (ctest runs the highest COST first): a fresh checkout has no cost
# data from earlier runs, and a two-minute test drawn last leaves one core idle while it runs.
set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES ${CMAKE_CURRENT_SOURCE_DIR}/test_properties.cmake)

# Docs that cannot rot (tests/scripts/check_docs.py): every relative link and image of the README,
# the CHANGELOG and docs/ resolves, and each page's runnable shell blocks run against this build.
# A command or option renamed in the code fails here until its docs say so too. Editing a page
# configures again, so a page that gains its first runnable block gets its test.
find_package(Python3 REQUIRED COMPONENTS Interpreter)
file(GLOB MAGICVO_DOC_PAGES CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/docs/*.md)
set(MAGICVO_DOC_PAGES ${PROJECT_SOURCE_DIR}/README.md ${PROJECT_SOURCE_DIR}/CHANGELOG.md ${MAGICVO_DOC_PAGES})
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${MAGICVO_DOC_PAGES})
set(MAGICVO_CHECK_DOCS ${CMAKE_CURRENT_SOURCE_DIR}/scripts/check_docs.py)
add_test(NAME Docs.LinksResolve COMMAND Python3::Interpreter ${MAGICVO_CHECK_DOCS} links ${MAGICVO_DOC_PAGES})
set_tests_properties(Docs.LinksResolve PROPERTIES LABELS once)
foreach(page IN LISTS MAGICVO_DOC_PAGES)
  file(STRINGS ${page} markers REGEX "^<!-- *docs-test: *run")
  if(markers)
    get_filename_component(name ${page} NAME_WE)
    add_test(NAME Docs.RunnableBlocks.${name}
             COMMAND Python3::Interpreter ${MAGICVO_CHECK_DOCS} run --build ${CMAKE_BINARY_DIR} ${page})
    set_tests_properties(Docs.RunnableBlocks.${name} PROPERTIES LABELS once TIMEOUT 900
                         ENVIRONMENT "MAGICVO_GEMM_TUNING_FILE=${CMAKE_CURRENT_BINARY_DIR}/no-gemm-tuning.json")
  endif()
endforeach()

# The Python package's suite (python/tests, pytest): this build's package (build/python) against
# this build's command. Without a package built (-DMAGICVO_PYTHON, which scripts/setup.sh gives)
# it cannot run, and says so: skipped, or failed where a full run is required (CI).
if(MAGICVO_PYTHON)
  add_test(NAME Python.Package COMMAND ${MAGICVO_PYTHON} -m pytest -q -p no:cacheprovider ${PROJECT_SOURCE_DIR}/python/tests)
  set_tests_properties(Python.Package PROPERTIES LABELS once TIMEOUT 900
                       ENVIRONMENT "PYTHONPATH=${CMAKE_BINARY_DIR}/python;MAGICVO_BUILD_DIR=${CMAKE_BINARY_DIR};MAGICVO_GEMM_TUNING_FILE=${CMAKE_CURRENT_BINARY_DIR}/no-gemm-tuning.json")
else()
  add_test(NAME Python.Package COMMAND sh -c "echo 'Python.Package: the package was not built (configure with -DMAGICVO_PYTHON=<python with nanobind>: scripts/setup.sh does)'; [ -n \"$MAGICVO_REQUIRE_FULL\" ] && exit 1; exit 77")
  set_tests_properties(Python.Package PROPERTIES LABELS once SKIP_RETURN_CODE 77)
endif()
