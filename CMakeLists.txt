cmake_minimum_required(VERSION 3.20)
project(flywheel VERSION 0.12.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O2 -DNDEBUG")

# make sanitize: AddressSanitizer + UndefinedBehaviorSanitizer on everything built here.
option(FLYWHEEL_SANITIZE "build with -fsanitize=address,undefined" OFF)
# make fuzz / make sanitize (one clang build serves both): ASan + UBSan everywhere, the
# fuzzer's coverage in the libraries, and the libFuzzer harnesses of fuzz/.
option(FLYWHEEL_FUZZ "clang: ASan + UBSan, and the libFuzzer harnesses in fuzz/" OFF)
if(FLYWHEEL_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
if(FLYWHEEL_FUZZ)
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Ceres REQUIRED)
find_package(SUNDIALS REQUIRED COMPONENTS cvodes nvecserial sunmatrixdense sunlinsoldense)
find_package(nlohmann_json 3 REQUIRED)
find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)

# ---- model/: physics only (no Ceres, no JSON) --------------------------------
add_library(flywheel_model
  model/parameters.cc
  model/pressure.cc
  model/engine.cc
  model/simulator.cc
  model/sensitivity.cc
  model/dense_inverse_solver.cc
  model/modal.cc
  model/orders.cc
  model/combustion.cc
  model/extensions/family.cc
  model/extensions/catalogue.cc
  model/extensions/structural.cc
  model/extensions/damper_law.cc
  model/extensions/parallel_spring.cc
  model/extensions/conrod.cc
  model/extensions/sensor_offset.cc
  model/extensions/aux_torque.cc
  model/extensions/turbo_compound.cc
  model/extensions/cylinder_deviation.cc
  model/extensions/friction.cc
  measure/instruments.cc
  measure/processing.cc
  measure/campaign.cc
)
target_include_directories(flywheel_model PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(flywheel_model PUBLIC Eigen3::Eigen Ceres::ceres
  SUNDIALS::cvodes_shared SUNDIALS::nvecserial_shared
  SUNDIALS::sunmatrixdense_shared SUNDIALS::sunlinsoldense_shared)
target_compile_options(flywheel_model PRIVATE -Wall -Wextra)

# ---- io/: the only code that touches JSON and files -------------------------
add_library(flywheel_io
  io/errors.cc
  io/json_reader.cc
  io/config.cc
  io/csv.cc
  io/output.cc
  io/paths.cc
  io/diadem.cc
  io/dataset.cc
  io/synth.cc
)
target_link_libraries(flywheel_io PUBLIC flywheel_model nlohmann_json::nlohmann_json)
target_compile_options(flywheel_io PRIVATE -Wall -Wextra)

# ---- estimator/: calibration, uncertainty, sensitivity (Ceres) ---------------
add_library(flywheel_estimator
  estimator/fit.cc
  estimator/fit_problem.cc
  estimator/block_server.cc
  estimator/stats.cc
  estimator/diagnose.cc
  estimator/fit_config.cc
  estimator/pressure_mapping.cc
  estimator/report.cc
  estimator/sensitivity_report.cc
  estimator/sensitivity_spec.cc
  estimator/cylinders.cc
)
target_link_libraries(flywheel_estimator PUBLIC flywheel_io)
target_compile_options(flywheel_estimator PRIVATE -Wall -Wextra)

# ---- parallel/: batch and distributed fit over MPI (issue 14) ------------------------
# MPI is optional: without it `flywheel batch` runs its jobs serially and `fit --distributed`
# runs the single-process fit. `make deps` installs Open MPI, so the default build has it.
find_package(MPI COMPONENTS CXX)
add_library(flywheel_parallel parallel/mpi_env.cc parallel/batch.cc parallel/distributed_fit.cc)
target_link_libraries(flywheel_parallel PUBLIC flywheel_estimator)
target_compile_options(flywheel_parallel PRIVATE -Wall -Wextra)
if(MPI_CXX_FOUND)
  target_link_libraries(flywheel_parallel PRIVATE MPI::MPI_CXX)
  target_compile_definitions(flywheel_parallel PRIVATE FLYWHEEL_HAVE_MPI=1)
  message(STATUS "flywheel: MPI found (${MPIEXEC_EXECUTABLE}): batch and fit --distributed run over ranks")
else()
  message(STATUS "flywheel: MPI not found: batch runs serially, fit --distributed as one process")
endif()
# ---- report/: self-contained HTML reports (issue 12) ---------------------------------
# The plotting library (Vega + Vega-Lite, pinned by report/js/package-lock.json) is put in
# report/js/node_modules by `make deps` (.ci/install-js); the build embeds its browser
# bundles into the binary (report/embed_js.cc), and every report inlines them.
set(FLYWHEEL_JS ${CMAKE_SOURCE_DIR}/report/js)
foreach(lib vega vega-lite)
  set(_installed ${FLYWHEEL_JS}/node_modules/${lib}/package.json)
  if(NOT EXISTS ${FLYWHEEL_JS}/node_modules/${lib}/build/${lib}.min.js OR NOT EXISTS ${_installed})
    message(FATAL_ERROR "the HTML reports' plotting library ${lib} is not installed in report/js/node_modules: "
                        "run `make deps` (it runs .ci/install-js: npm ci from report/js/package-lock.json)")
  endif()
  file(READ ${FLYWHEEL_JS}/package.json _pinned_json)
  string(JSON _pinned GET "${_pinned_json}" dependencies ${lib})
  file(READ ${_installed} _installed_json)
  string(JSON _version GET "${_installed_json}" version)
  if(NOT _version STREQUAL _pinned)
    message(FATAL_ERROR "report/js/node_modules holds ${lib} ${_version}, report/js/package.json pins ${_pinned}: run `make deps`")
  endif()
  string(TOUPPER ${lib} _up)
  string(REPLACE "-" "_" _up ${_up})
  set(FLYWHEEL_${_up}_VERSION ${_version})
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${_installed} ${FLYWHEEL_JS}/package.json)
endforeach()
add_executable(flywheel_embed_js report/embed_js.cc)
add_custom_command(OUTPUT ${CMAKE_BINARY_DIR}/report_library.cc
  COMMAND flywheel_embed_js ${CMAKE_BINARY_DIR}/report_library.cc
          kVegaJs=${FLYWHEEL_JS}/node_modules/vega/build/vega.min.js
          kVegaLiteJs=${FLYWHEEL_JS}/node_modules/vega-lite/build/vega-lite.min.js
  DEPENDS flywheel_embed_js ${FLYWHEEL_JS}/node_modules/vega/build/vega.min.js
          ${FLYWHEEL_JS}/node_modules/vega-lite/build/vega-lite.min.js
  COMMENT "embedding Vega ${FLYWHEEL_VEGA_VERSION} and Vega-Lite ${FLYWHEEL_VEGA_LITE_VERSION}")
add_library(flywheel_report report/plot_specs.cc report/html_report.cc ${CMAKE_BINARY_DIR}/report_library.cc)
target_link_libraries(flywheel_report PUBLIC flywheel_io)
target_compile_options(flywheel_report PRIVATE -Wall -Wextra)
target_compile_definitions(flywheel_report PRIVATE FLYWHEEL_VERSION="${PROJECT_VERSION}"
  FLYWHEEL_VEGA_VERSION="${FLYWHEEL_VEGA_VERSION}" FLYWHEEL_VEGA_LITE_VERSION="${FLYWHEEL_VEGA_LITE_VERSION}")

# ---- CLI --------------------------------------------------------------------
add_executable(flywheel
  cli/main.cc
  cli/common.cc
  cli/cmd_simulate.cc
  cli/cmd_modal.cc
  cli/cmd_orders.cc
  cli/cmd_print_config.cc
  cli/cmd_synth.cc
  cli/cmd_import.cc
  cli/cmd_spacing.cc
  cli/cmd_fit.cc
  cli/cmd_check.cc
  cli/cmd_sensitivity.cc
  cli/cmd_diagnose.cc
  cli/cmd_check_diagnosis.cc
  cli/cmd_cylinders.cc
  cli/cmd_batch.cc
  cli/cmd_report.cc
)
target_link_libraries(flywheel PRIVATE flywheel_estimator flywheel_parallel flywheel_report)
target_compile_definitions(flywheel PRIVATE FLYWHEEL_SOURCE_DIR="${CMAKE_SOURCE_DIR}")

# ---- fuzzing (make fuzz) -------------------------------------------------------
if(FLYWHEEL_FUZZ)
  add_custom_target(fuzz_targets)
  foreach(t json_configs dat raw_record point_campaign pressure_csv)
    add_executable(fuzz_${t} fuzz/fuzz_${t}.cc)
    target_link_libraries(fuzz_${t} PRIVATE flywheel_estimator)
    target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer)
    target_compile_definitions(fuzz_${t} PRIVATE FLYWHEEL_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
    add_dependencies(fuzz_targets fuzz_${t})
  endforeach()
endif()

# ---- tests ------------------------------------------------------------------
enable_testing()
file(GLOB FLYWHEEL_TEST_SOURCES ${CMAKE_SOURCE_DIR}/tests/*_test.cc)
add_executable(flywheel_tests ${FLYWHEEL_TEST_SOURCES})
target_link_libraries(flywheel_tests PRIVATE flywheel_estimator flywheel_parallel flywheel_report GTest::gtest_main)
target_compile_definitions(flywheel_tests PRIVATE
  FLYWHEEL_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
  FLYWHEEL_CLI="$<TARGET_FILE:flywheel>")
# The MPI tests (tests/mpi_test.cc) run build/flywheel under mpirun; empty without MPI.
if(MPI_CXX_FOUND)
  target_compile_definitions(flywheel_tests PRIVATE FLYWHEEL_MPIEXEC="${MPIEXEC_EXECUTABLE}")
endif()
add_dependencies(flywheel_tests flywheel)
include(GoogleTest)
gtest_discover_tests(flywheel_tests WORKING_DIRECTORY ${CMAKE_SOURCE_DIR}
  DISCOVERY_TIMEOUT 60)
# Every find_package / find_program above has its Debian package in the Makefile's DEBS
# (or FUZZ_DEBS): a machine that already has a package cannot hide a missing entry.
add_test(NAME BuildDependencies.InstallListCoversCMake
  COMMAND ${CMAKE_SOURCE_DIR}/tests/check_deps.sh ${CMAKE_SOURCE_DIR})
# The demo's HTML report rendered in headless Chromium (issue 12; tests/report_browser_test.py).
add_test(NAME Report.DemoRendersInChromium
  COMMAND /usr/bin/python3 ${CMAKE_SOURCE_DIR}/tests/report_browser_test.py --flywheel $<TARGET_FILE:flywheel>
          --work ${CMAKE_BINARY_DIR}/report-browser-test)
# About 2.5 min of CPU (three fits, a sensitivity study, a narrowed diagnosis); far longer in
# wall time on a loaded 2-core machine.
set_tests_properties(Report.DemoRendersInChromium PROPERTIES TIMEOUT 3000)
# The blind withheld-effect suite's four CI cases (issue 11: one strong effect, one pair, one
# effect-free campaign, one parameter error), each synthesised, diagnosed blind with the simple
# model and checked against its truth's class (benchmarks/diagnosis/run.sh --ci --check).
add_test(NAME Diagnose.BlindSuiteCiCases
  COMMAND ${CMAKE_COMMAND} -E env BUILD=${CMAKE_BINARY_DIR} OUT=${CMAKE_BINARY_DIR}/bench-diagnosis-ci
          ${CMAKE_SOURCE_DIR}/benchmarks/diagnosis/run.sh --ci --check)
set_tests_properties(Diagnose.BlindSuiteCiCases PROPERTIES TIMEOUT 3000)

# ---- benchmarks -------------------------------------------------------------
add_executable(flywheel_bench benchmarks/bench_simulator.cc)
target_link_libraries(flywheel_bench PRIVATE flywheel_estimator benchmark::benchmark)
target_compile_definitions(flywheel_bench PRIVATE FLYWHEEL_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
add_executable(flywheel_bench_fit benchmarks/bench_fit.cc)
target_link_libraries(flywheel_bench_fit PRIVATE flywheel_estimator)
target_compile_definitions(flywheel_bench_fit PRIVATE FLYWHEEL_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
# Cylinder-imbalance fast path: cost per estimate (issue 15)
add_executable(flywheel_bench_cylinders benchmarks/bench_cylinders.cc)
target_link_libraries(flywheel_bench_cylinders PRIVATE flywheel_estimator)
target_compile_definitions(flywheel_bench_cylinders PRIVATE FLYWHEEL_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
# Issue 13: forward cycles (fixed-step RK4, CVODES, the RHS paths) next to the SciPy peer.
add_executable(flywheel_bench_cycle benchmarks/bench_cycle.cc)
target_link_libraries(flywheel_bench_cycle PRIVATE flywheel_estimator)
