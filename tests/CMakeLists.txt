include(GoogleTest)

function(hasel_test name label)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE GTest::gtest_main GTest::gmock hasel::warnings ${HASEL_TEST_LIBS})
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  # The tests' own sources at -O1: the code they test is in the libraries, built as configured;
  # test bodies gain nothing from -O3 and took 28 % of CI's build (docs/PERFORMANCE.md, "CI").
  if(CMAKE_BUILD_TYPE STREQUAL "Release")
    target_compile_options(${name} PRIVATE -O1)
  endif()
  gtest_discover_tests(${name} PROPERTIES LABELS ${label} DISCOVERY_TIMEOUT 30)
endfunction()

set(HASEL_TEST_LIBS hasel::experiments hasel::rig hasel::drivers_sim nlohmann_json::nlohmann_json)
hasel_test(unit_tests unit
  unit/kinematics_test.cpp
  unit/trajectory_test.cpp
  unit/setpoint_follower_test.cpp
  unit/tracking_metrics_test.cpp
  unit/polynomial_model_test.cpp
  unit/front_end_test.cpp
  unit/carrier_tracker_test.cpp
  unit/pid_test.cpp
  unit/output_stage_test.cpp
  unit/sim_rig_test.cpp
  unit/rig_config_test.cpp
  unit/realtime_test.cpp
  unit/rest_monitor_test.cpp
  unit/wake_signal_test.cpp
  unit/controller_factory_test.cpp
  unit/rig_assembly_test.cpp
  unit/calibration_path_test.cpp)
target_compile_definitions(unit_tests PRIVATE HASEL_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# The paper's protocol end to end, and the same seed giving byte-identical JSON.
add_test(NAME experiments.paper_acceptance
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/experiments/check_paper.py $<TARGET_FILE:shoulder-sim>)
set_tests_properties(experiments.paper_acceptance PROPERTIES LABELS experiments TIMEOUT 300)
# shoulder-sim sweep: its runs are the paper protocol's, its summary is computed from them.
add_test(NAME experiments.sweep
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/experiments/check_sweep.py $<TARGET_FILE:shoulder-sim>)
set_tests_properties(experiments.sweep PROPERTIES LABELS experiments TIMEOUT 600)
# ff-pi's feedback fade-in: the rigs that latched at the start of every self-sensing run track.
add_test(NAME experiments.engage
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/experiments/check_engage.py $<TARGET_FILE:shoulder-sim> ${PROJECT_SOURCE_DIR})
set_tests_properties(experiments.engage PROPERTIES LABELS experiments TIMEOUT 300)

# Docs that stay true (issue 15): every command block of README.md and docs/CLI.md marked runnable
# runs, against a shoulderd of its own where it needs one, and its output's shape is checked (the
# marking: tests/docs/run_doc_blocks.py); the countable claims (the fault codes) are checked
# against the code. About 8 s and 0.1 s.
add_test(NAME docs.blocks COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/docs/run_doc_blocks.py
  --build-dir ${CMAKE_BINARY_DIR} --junitxml ${CMAKE_CURRENT_BINARY_DIR}/docs.blocks.junit.xml README.md docs/CLI.md)
set_tests_properties(docs.blocks PROPERTIES LABELS docs TIMEOUT 180)
add_test(NAME docs.claims COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/docs/check_claims.py)
set_tests_properties(docs.claims PROPERTIES LABELS docs TIMEOUT 30)

set(HASEL_TEST_LIBS hasel::experiments hasel::rig hasel::drivers_sim nlohmann_json::nlohmann_json)
hasel_test(safety_tests safety safety/interlock_test.cpp safety/property_test.cpp safety/supervisor_checks_test.cpp
  safety/motion_envelope_test.cpp safety/limit_cycle_test.cpp safety/estimator_rest_test.cpp safety/timing_budget_test.cpp
  safety/hv_enable_test.cpp safety/mocap_age_test.cpp)

# shoulderd end to end over gRPC on loopback (pytest, Debian's python3-grpcio), in two halves that
# ctest runs side by side (-j2): one pytest process of every file was the suite's critical path
# (5.6 of its 8.6 minutes, the other core mostly idle). The halves tolerate each other as they
# tolerate two busy processes (docs/PERFORMANCE.md): every daemon has its own port (0), runs dir
# and temp files. The daqmx backend's file runs on its own below (label hardware).
# Balanced by their times in a -j2 run (build/tests/*.junit.xml): about 220 s each.
set(HASEL_INTEGRATION_A test_shoulderd.py test_qtm.py test_qtm_rt_protocol.py test_load.py test_startup.py test_runs.py test_workspace.py
  test_teleop.py test_schema.py test_arming.py test_envelope.py test_pip_install.py)
set(HASEL_INTEGRATION_B test_api.py test_cli.py test_hostile.py test_python_client.py test_security.py
  test_semantics.py)
# Every pytest and node --test run also writes a JUnit report, build/tests/<ctest name>.junit.xml:
# scripts/test.sh's summary names each failed case from it (file::name and its first failure line),
# where ctest alone counts a whole file of cases as one test. xunit1 gives each case its file and
# line; the rootdir makes the file relative to the source tree (tests/integration/test_x.py).
function(hasel_pytest_report out name)
  set(${out} -o junit_family=xunit1 --rootdir=${PROJECT_SOURCE_DIR}
      --junitxml=${CMAKE_CURRENT_BINARY_DIR}/${name}.junit.xml PARENT_SCOPE)
endfunction()
foreach(half A B)
  list(TRANSFORM HASEL_INTEGRATION_${half} PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/integration/ OUTPUT_VARIABLE files)
  hasel_pytest_report(report integration.shoulderd_${half})
  add_test(NAME integration.shoulderd_${half}
    COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider ${files} ${report}
            --shoulderd $<TARGET_FILE:shoulderd> --shoulder-sim $<TARGET_FILE:shoulder-sim>)
  set_tests_properties(integration.shoulderd_${half} PROPERTIES LABELS integration TIMEOUT 600
    ENVIRONMENT "PYTHONPATH=${PROJECT_SOURCE_DIR}/clients/python:${CMAKE_BINARY_DIR}/python:${CMAKE_CURRENT_SOURCE_DIR}/integration")
endforeach()
# Every test file is in one half (a new one left out would never run).
file(GLOB hasel_integration_files RELATIVE ${CMAKE_CURRENT_SOURCE_DIR}/integration ${CMAKE_CURRENT_SOURCE_DIR}/integration/test_*.py)
list(REMOVE_ITEM hasel_integration_files ${HASEL_INTEGRATION_A} ${HASEL_INTEGRATION_B} test_daqmx_backend.py
  test_paper_controller.py)
if(hasel_integration_files)
  message(FATAL_ERROR "tests/integration: ${hasel_integration_files} in neither half of integration.shoulderd (tests/CMakeLists.txt)")
endif()

set(HASEL_TEST_LIBS hasel::service)
hasel_test(service_unit_tests unit unit/auth_test.cpp unit/recorder_test.cpp unit/request_limits_test.cpp
  unit/fault_log_tail_test.cpp unit/backend_extras_test.cpp unit/state_pick_test.cpp unit/encoded_ticks_test.cpp)

set(HASEL_TEST_LIBS hasel::web_gateway)
hasel_test(web_unit_tests unit unit/web_gateway_test.cpp)

# The operator console in Debian's chromium, headless, driven by playwright-core (issue 14):
# shoulderd and shoulder-web on free ports, one tab per test. ctest -L web.
add_test(NAME web.console COMMAND node --test --test-reporter=spec --test-reporter-destination=stdout
  --test-reporter=junit --test-reporter-destination=${CMAKE_CURRENT_BINARY_DIR}/web.console.junit.xml
  ${CMAKE_CURRENT_SOURCE_DIR}/web/console.test.mjs)
set_tests_properties(web.console PROPERTIES LABELS web TIMEOUT 600 COST 120
  ENVIRONMENT "SHOULDERD=$<TARGET_FILE:shoulderd>;SHOULDER_WEB=$<TARGET_FILE:shoulder-web>")

set(HASEL_TEST_LIBS hasel::drivers_qtm hasel::drivers_sim)
hasel_test(qtm_unit_tests unit unit/qtm_protocol_test.cpp unit/qtm_loopback_test.cpp unit/qtm_server_test.cpp)

# The tick never allocates: a binary of its own, since it replaces the global operator new.
set(HASEL_TEST_LIBS hasel::experiments hasel::rig hasel::drivers_sim)
hasel_test(tick_allocation_tests safety safety/tick_allocation_test.cpp)

# Arbitrary bytes as each RPC's request, through the service in process (tests/fuzz; issue 11).
if(HASEL_FUZZ)
  add_executable(service_request_fuzz fuzz/service_request_fuzz.cpp)
  target_link_libraries(service_request_fuzz PRIVATE hasel::service hasel::warnings)
  target_link_options(service_request_fuzz PRIVATE -fsanitize=fuzzer)
endif()

# The fake NI-DAQmx library (tests/fake_nidaqmx; issue 12): DAQmx's C functions with the simulated
# rig behind them, as build/lib/libfake_nidaqmx.so. It compiles its own copy of the simulated rig,
# its cameras' QTM server (with the QTM packet layer) and the output stage (their static libraries
# are not position independent), with every symbol but the DAQmx functions and its test hooks
# hidden.
add_library(fake_nidaqmx SHARED fake_nidaqmx/fake_nidaqmx.cpp
  ${PROJECT_SOURCE_DIR}/drivers/sim/src/sim_rig.cpp ${PROJECT_SOURCE_DIR}/drivers/sim/src/sim_params.cpp
  ${PROJECT_SOURCE_DIR}/drivers/sim/src/fault_script.cpp ${PROJECT_SOURCE_DIR}/safety/src/output_stage.cpp
  ${PROJECT_SOURCE_DIR}/drivers/sim/src/qtm_server.cpp ${PROJECT_SOURCE_DIR}/drivers/sim/src/qtm_parameters.cpp
  ${PROJECT_SOURCE_DIR}/drivers/sim/src/sim_qtm_cameras.cpp
  ${PROJECT_SOURCE_DIR}/drivers/qtm/src/protocol.cpp)
target_include_directories(fake_nidaqmx PRIVATE ${PROJECT_SOURCE_DIR}/drivers/sim/include
  ${PROJECT_SOURCE_DIR}/safety/include ${PROJECT_SOURCE_DIR}/drivers/daqmx/include ${PROJECT_SOURCE_DIR}/drivers/qtm/include)
target_link_libraries(fake_nidaqmx PRIVATE hasel::drivers Boost::headers Threads::Threads hasel::warnings)
set_target_properties(fake_nidaqmx PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
# Boost.Asio's template statics would otherwise be STB_GNU_UNIQUE, exported and bound process-wide
# to shoulderd's own Asio (its QTM client): the fake keeps its copy to itself.
target_compile_options(fake_nidaqmx PRIVATE -fno-gnu-unique)

# The NI-DAQmx backend against the fake: label `hardware`.
set(HASEL_TEST_LIBS hasel::drivers_daqmx hasel::rig yaml-cpp ${CMAKE_DL_LIBS})
hasel_test(daqmx_tests hardware daqmx/daqmx_backend_test.cpp daqmx/daqmx_config_test.cpp daqmx/daqmx_loop_test.cpp
  daqmx/daqmx_interlock_test.cpp
  daqmx/daqmx_drift_test.cpp daqmx/daqmx_start_test.cpp)
add_dependencies(daqmx_tests fake_nidaqmx)
target_compile_definitions(daqmx_tests PRIVATE FAKE_NIDAQMX_PATH="$<TARGET_FILE:fake_nidaqmx>"
  HASEL_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# shoulderd on backend daqmx against the fake, end to end (real time: about 2.5 minutes).
hasel_pytest_report(report hardware.shoulderd_daqmx)
add_test(NAME hardware.shoulderd_daqmx
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/integration/test_daqmx_backend.py ${report}
          --shoulderd $<TARGET_FILE:shoulderd> --shoulder-sim $<TARGET_FILE:shoulder-sim>
          --fake-nidaqmx $<TARGET_FILE:fake_nidaqmx>)
# The longest first (ctest starts the highest COST first; a clean clone has no cost data): the
# daqmx file (about 190 s, real time) beside half A, then half B, with the short tests in the
# slot the daqmx file frees. In number order the daqmx file started last, after A, and the run
# waited for it alone: 330 s of ctest where this order should take about 275.
# The paper's controller against shoulder-sim (about 35 s of CPU): on its own, so that it fills
# the slot the daqmx file frees instead of lengthening half A.
hasel_pytest_report(report integration.paper_controller)
add_test(NAME integration.paper_controller
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/integration/test_paper_controller.py ${report}
          --shoulderd $<TARGET_FILE:shoulderd> --shoulder-sim $<TARGET_FILE:shoulder-sim>)
set_tests_properties(integration.paper_controller PROPERTIES LABELS integration COST 100 TIMEOUT 600
  ENVIRONMENT "PYTHONPATH=${PROJECT_SOURCE_DIR}/clients/python:${CMAKE_BINARY_DIR}/python:${CMAKE_CURRENT_SOURCE_DIR}/integration")
set_tests_properties(integration.shoulderd_A PROPERTIES COST 200)
set_tests_properties(integration.shoulderd_B PROPERTIES COST 150)
set_tests_properties(hardware.shoulderd_daqmx PROPERTIES LABELS hardware TIMEOUT 400 COST 300
  ENVIRONMENT "PYTHONPATH=${PROJECT_SOURCE_DIR}/clients/python:${CMAKE_BINARY_DIR}/python:${CMAKE_CURRENT_SOURCE_DIR}/integration")
