# Tests mirror the source tree. Each folder adds its own binaries with
# mdf_add_test(); labels: unit, parity, integration, slow; fuzz/ adds label
# fuzz (its targets replaying their corpora).
add_subdirectory(common)
add_subdirectory(proto)
foreach(_dir model train server client sim_client fuzz)
  mdf_add_optional_subdirectory(${_dir})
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
