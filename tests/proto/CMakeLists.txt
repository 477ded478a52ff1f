mdf_add_test(proto_contract_test SOURCES proto_contract_test.cc
  DEPS mdf::mdf_proto)
target_compile_definitions(proto_contract_test PRIVATE
  MDF_PROTO_DESCRIPTOR_SET="${MDF_PROTO_DESCRIPTOR_SET}")
add_dependencies(proto_contract_test mdf_proto_descriptor_set)
