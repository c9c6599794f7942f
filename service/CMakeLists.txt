# The service: the rig runtime, the gRPC server and shoulderd. The only layer that knows gRPC.

add_library(hasel_service src/backend_extras.cpp src/runtime.cpp src/runtime_events.cpp src/runtime_calibration.cpp src/runtime_loop.cpp src/grpc_service.cpp src/grpc_reading.cpp src/grpc_lease.cpp src/grpc_commands.cpp src/grpc_trajectories.cpp src/grpc_teleop.cpp src/recorder.cpp src/auth.cpp src/work_queue.cpp src/rig_lock.cpp
  src/request_limits.cpp src/parse_errors.cpp src/fault_log_tail.cpp)
target_include_directories(hasel_service PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_service PUBLIC hasel::experiments hasel::proto gRPC::grpc++
  PRIVATE nlohmann_json::nlohmann_json yaml-cpp spdlog::spdlog hasel::warnings)
add_library(hasel::service ALIAS hasel_service)

add_executable(shoulderd src/main.cpp)
target_compile_definitions(shoulderd PRIVATE HASEL_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_link_libraries(shoulderd PRIVATE hasel::service hasel::version spdlog::spdlog gRPC::grpc++_reflection hasel::warnings)
if(TARGET CLI11::CLI11)
  target_link_libraries(shoulderd PRIVATE CLI11::CLI11)
endif()
