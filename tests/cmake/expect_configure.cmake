# cmake -P driver of one guard case (tests/cmake/CMakeLists.txt): configures
# the fixture project for CASE in WORK and checks the outcome.
file(REMOVE_RECURSE ${WORK})
execute_process(
  COMMAND ${CMAKE_COMMAND} -S ${FIXTURE} -B ${WORK} -G ${GENERATOR}
          -DCMAKE_MAKE_PROGRAM=${MAKE_PROGRAM} -DCASE=${CASE}
          -DMDF_HELPERS=${HELPERS}
  RESULT_VARIABLE rc
  OUTPUT_VARIABLE out
  ERROR_VARIABLE err)
set(log "${out}\n${err}")

if(CASE STREQUAL "complete_tree_configures")
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "the complete fixture did not configure:\n${log}")
  endif()
  return()
endif()

if(CASE STREQUAL "missing_folder_is_a_configure_error")
  set(expected "absent/CMakeLists.txt is missing. 'absent' is part of the build")
else()
  set(expected "golden_parity_test needs data/absent.json, which is missing")
endif()
if(rc EQUAL 0)
  message(FATAL_ERROR "configured without complaint; expected an error "
                      "saying '${expected}':\n${log}")
endif()
string(REPLACE "\n" " " flat "${err}")
string(REGEX REPLACE " +" " " flat "${flat}")
string(FIND "${flat}" "${expected}" at)
if(at EQUAL -1)
  message(FATAL_ERROR "the configure failed, but without saying "
                      "'${expected}':\n${log}")
endif()
