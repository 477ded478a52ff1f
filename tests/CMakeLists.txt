# Tests mirror the source tree. Each folder adds its own binaries with
# mdf_add_test(); labels: unit, parity, integration, slow.
add_subdirectory(common)
add_subdirectory(proto)
foreach(_dir model train server client sim_client)
  mdf_add_optional_subdirectory(${_dir})
endforeach()
