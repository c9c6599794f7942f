# Safety: the supervisor, the one output pipeline to the amplifiers, watchdog, fault log.
add_library(hasel_safety src/output_stage.cpp src/supervisor.cpp src/fault.cpp src/watchdog.cpp
  src/sensing_expectation.cpp src/fault_log.cpp)
target_include_directories(hasel_safety PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_safety PUBLIC hasel::drivers hasel::control Boost::headers Threads::Threads
  PRIVATE nlohmann_json::nlohmann_json hasel::warnings)
add_library(hasel::safety ALIAS hasel_safety)
