# Motion capture from Qualisys Track Manager over its RT protocol (shared/reference/qtm-rt-protocol.md):
# the packet layer (framing, 6D parsing, building) and the Boost.Asio client.
add_library(hasel_drivers_qtm src/protocol.cpp src/qtm_client.cpp)
target_include_directories(hasel_drivers_qtm PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_drivers_qtm PUBLIC hasel::drivers Eigen3::Eigen Boost::headers Threads::Threads
  PRIVATE tinyxml2::tinyxml2 hasel::warnings)
add_library(hasel::drivers_qtm ALIAS hasel_drivers_qtm)
