# Tests mirror the source tree (tests/model/train/ tests model/train/). Each
# folder adds its own binaries with mdf_add_test(); labels: unit, parity,
# integration, slow; fuzz/ adds label fuzz (its targets replaying their
# corpora). Every folder is required: a missing one is a configure error.
foreach(_dir common proto model server client sim_client fuzz cmake)
  mdf_add_required_subdirectory(${_dir})
endforeach()

# The evaluation tables' Python side (scripts/*.py): standard-library
# unittest, no pytest needed.
find_package(Python3 COMPONENTS Interpreter)
if(Python3_Interpreter_FOUND)
  add_test(NAME scripts_eval_reports_test
           COMMAND ${Python3_EXECUTABLE}
                   ${CMAKE_CURRENT_SOURCE_DIR}/scripts/eval_reports_test.py)
  set_tests_properties(scripts_eval_reports_test PROPERTIES
                       LABELS unit TIMEOUT 120)
  add_test(NAME scripts_anomaly_sweep_table_test
           COMMAND ${Python3_EXECUTABLE}
                   ${CMAKE_CURRENT_SOURCE_DIR}/scripts/anomaly_sweep_table_test.py)
  set_tests_properties(scripts_anomaly_sweep_table_test PROPERTIES
                       LABELS unit TIMEOUT 120)
endif()
