# The simulated rig: a physical model of the paper's shoulder behind the driver interfaces.
add_library(hasel_drivers_sim
  src/sim_params.cpp
  src/sim_rig.cpp
  src/single_hasel_rig.cpp
  src/fault_script.cpp
  src/qtm_server.cpp)
target_include_directories(hasel_drivers_sim PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_drivers_sim PUBLIC hasel::drivers hasel::drivers_qtm PRIVATE Boost::headers hasel::warnings)
add_library(hasel::drivers_sim ALIAS hasel_drivers_sim)
