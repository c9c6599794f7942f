# Motion capture from Qualisys Track Manager over its RT protocol (shared/reference/qtm-rt-protocol.md):
# the packet layer (framing, 6D parsing, building) and the Boost.Asio client.
add_library(hasel_drivers_qtm src/protocol.cpp src/qtm_client.cpp)
target_include_directories(hasel_drivers_qtm PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_drivers_qtm PUBLIC hasel::drivers Eigen3::Eigen Boost::headers Threads::Threads
  PRIVATE tinyxml2::tinyxml2 hasel::warnings)
add_library(hasel::drivers_qtm ALIAS hasel_drivers_qtm)

# qtm-probe: checks a QTM from the rig's side and calibrates the transform from the rest pose.
add_executable(qtm-probe src/qtm_probe_main.cpp)
target_link_libraries(qtm-probe PRIVATE hasel::drivers_qtm hasel::version nlohmann_json::nlohmann_json hasel::warnings)
if(TARGET CLI11::CLI11)
  target_link_libraries(qtm-probe PRIVATE CLI11::CLI11)
endif()
