# The rig loop (the tick), rig configuration and recording. No gRPC here: service/ wraps it.
add_library(hasel_rig src/rig_loop.cpp src/rig_assembly.cpp src/rig_config.cpp src/sim_plant_config.cpp src/realtime_runner.cpp)
target_include_directories(hasel_rig PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_rig PUBLIC hasel::drivers hasel::drivers_qtm hasel::estimation hasel::control hasel::safety
  hasel::drivers_daqmx Threads::Threads PRIVATE yaml-cpp hasel::warnings)
add_library(hasel::rig ALIAS hasel_rig)
