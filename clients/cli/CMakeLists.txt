# One executable; cli_common.h, commands.h, number_option.h and replace_file.h are private to it.
add_executable(shoulderctl
  shoulderctl.cpp
  cli_common.cpp
  number_option.cpp
  replace_file.cpp
  commands_read.cpp
  commands_runs.cpp
  commands_motion.cpp
  commands_run.cpp
  commands_jog.cpp
  commands_config.cpp)
target_link_libraries(shoulderctl PRIVATE hasel::common hasel::version hasel::proto gRPC::grpc++ nlohmann_json::nlohmann_json hasel::warnings)
if(TARGET CLI11::CLI11)
  target_link_libraries(shoulderctl PRIVATE CLI11::CLI11)
endif()
# gRPC's and the stubs' headers, compiled once for the nine sources, and -O1: a command line waits
# on the network, never on its own code (CI's 20-minute budget, docs/PERFORMANCE.md "CI").
target_precompile_headers(shoulderctl PRIVATE <grpcpp/grpcpp.h> <hasel/shoulder/v1/shoulder.grpc.pb.h> <nlohmann/json.hpp>)
if(CMAKE_BUILD_TYPE STREQUAL "Release")
  target_compile_options(shoulderctl PRIVATE -O1)
endif()
