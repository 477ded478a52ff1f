# Project-wide CMake helpers.

# Warnings for project targets only; imported (system) targets stay quiet.
function(mdf_target_warnings target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic
                         -Wno-unused-parameter)
  if(MDF_WERROR)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
endfunction()

# TSan builds: every executable gets the annotations that make Debian's
# uninstrumented absl::Mutex / CondVar / Notification visible to TSan
# (common/tsan_absl_sync.cc).
function(mdf_tsan_sync target)
  if("thread" IN_LIST MDF_SANITIZE)
    target_sources(${target} PRIVATE
                   ${PROJECT_SOURCE_DIR}/common/tsan_absl_sync.cc)
    target_link_libraries(${target} PRIVATE absl::synchronization
                                            absl::status ${CMAKE_DL_LIBS})
  endif()
endfunction()

# mdf_add_library(name SOURCES ... [DEPS ...] [PRIVATE_DEPS ...])
# A project library with the repository root on its include path, so headers
# are included as "model/engine.h", plus an mdf:: namespaced alias.
function(mdf_add_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;PRIVATE_DEPS" ${ARGN})
  add_library(${name} ${ARG_SOURCES})
  add_library(mdf::${name} ALIAS ${name})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR}
                                            ${PROJECT_BINARY_DIR})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS} PRIVATE ${ARG_PRIVATE_DEPS})
  mdf_target_warnings(${name})
endfunction()

# mdf_add_executable(name SOURCES ... [DEPS ...])
function(mdf_add_executable name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS})
  mdf_target_warnings(${name})
  mdf_tsan_sync(${name})
endfunction()

# mdf_add_test(name SOURCES ... [DEPS ...] [LABELS unit|parity|integration|slow|learning]
#              [TIMEOUT seconds] [RUN_SERIAL])
# One GoogleTest binary; every TEST in it becomes a ctest test carrying LABELS
# (one label: gtest_discover_tests flattens a list into separate properties).
# RUN_SERIAL: ctest runs each of its tests alone (tests that use every core,
# e.g. training, only slow each other down when run side by side).
function(mdf_add_test name)
  cmake_parse_arguments(ARG "RUN_SERIAL" "TIMEOUT" "SOURCES;DEPS;LABELS" ${ARGN})
  if(NOT ARG_LABELS)
    set(ARG_LABELS unit)
  endif()
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 120)
  endif()
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gmock GTest::gtest
                                        GTest::gtest_main)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE
    MDF_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    MDF_BINARY_DIR="${PROJECT_BINARY_DIR}")
  mdf_target_warnings(${name})
  mdf_tsan_sync(${name})
  gtest_discover_tests(${name}
    WORKING_DIRECTORY ${PROJECT_BINARY_DIR}
    PROPERTIES LABELS "${ARG_LABELS}" TIMEOUT ${ARG_TIMEOUT}
               RUN_SERIAL ${ARG_RUN_SERIAL}
    DISCOVERY_TIMEOUT 60)
endfunction()

# Adds a folder of the build. One that is missing (a partial checkout, a
# folder moved without its CMake lists) stops the configure: skipping it
# would silently drop its targets and tests.
macro(mdf_add_required_subdirectory dir)
  if(NOT EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    message(FATAL_ERROR
      "MDF: ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt is missing. "
      "'${dir}' is part of the build; restore it (git checkout -- ${dir}) "
      "rather than configuring without it.")
  endif()
  add_subdirectory(${dir})
endmacro()

# mdf_require_test_data(test file...)
# The files `test` reads at run time (paths relative to the repository
# root) must exist: a missing one stops the configure instead of leaving a
# test that cannot pass, or none. Deleting one later re-runs the configure.
function(mdf_require_test_data test)
  foreach(_file ${ARGN})
    set(_path ${PROJECT_SOURCE_DIR}/${_file})
    if(NOT EXISTS ${_path})
      message(FATAL_ERROR
        "MDF: ${test} needs ${_file}, which is missing. It is checked in: "
        "restore it (git checkout -- ${_file}) or regenerate it as the "
        "test's source says.")
    endif()
    set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${_path})
  endforeach()
endfunction()
