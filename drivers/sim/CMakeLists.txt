# The simulated rig: a physical model of the paper's shoulder behind the driver interfaces.
add_library(hasel_drivers_sim
  src/sim_params.cpp
  src/sim_rig.cpp
  src/single_hasel_rig.cpp
  src/fault_script.cpp
  src/qtm_server.cpp
  src/qtm_parameters.cpp
  src/sim_qtm_cameras.cpp
  src/sim_backend.cpp)
target_include_directories(hasel_drivers_sim PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_drivers_sim PUBLIC hasel::drivers hasel::drivers_qtm PRIVATE Boost::headers hasel::warnings)
add_library(hasel::drivers_sim ALIAS hasel_drivers_sim)

# qtm-sim: the simulated QTM RT server as a standalone executable.
add_executable(qtm-sim src/qtm_sim_main.cpp)
target_link_libraries(qtm-sim PRIVATE hasel::drivers_sim hasel::version hasel::warnings)
if(TARGET CLI11::CLI11)
  target_link_libraries(qtm-sim PRIVATE CLI11::CLI11)
endif()
