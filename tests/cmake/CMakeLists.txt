# The configure-time guards of cmake/MdfHelpers.cmake, on a fixture project
# (fixture/): a missing folder and a missing test-data file each stop the
# configure with a message naming them; a complete tree configures.
foreach(_case missing_folder_is_a_configure_error
              missing_test_data_is_a_configure_error
              complete_tree_configures)
  add_test(NAME cmake_${_case}
           COMMAND ${CMAKE_COMMAND}
                   -DCASE=${_case}
                   -DHELPERS=${PROJECT_SOURCE_DIR}/cmake
                   -DFIXTURE=${CMAKE_CURRENT_SOURCE_DIR}/fixture
                   -DWORK=${CMAKE_CURRENT_BINARY_DIR}/${_case}
                   -DGENERATOR=${CMAKE_GENERATOR}
                   -DMAKE_PROGRAM=${CMAKE_MAKE_PROGRAM}
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/expect_configure.cmake)
  set_tests_properties(cmake_${_case} PROPERTIES LABELS unit TIMEOUT 60)
endforeach()
