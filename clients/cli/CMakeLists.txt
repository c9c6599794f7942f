# One executable; cli_common.h is private to it.
add_executable(shoulderctl shoulderctl.cpp cli_common.cpp)
target_link_libraries(shoulderctl PRIVATE hasel::common hasel::proto gRPC::grpc++ nlohmann_json::nlohmann_json hasel::warnings)
if(TARGET CLI11::CLI11)
  target_link_libraries(shoulderctl PRIVATE CLI11::CLI11)
endif()
