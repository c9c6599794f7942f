# The Qualisys Track Manager real-time protocol (shared/reference/qtm-rt-protocol.md). So far the
# packet layer (framing, 6D parsing, building); the Boost.Asio client and qtm-sim build on it.
add_library(hasel_drivers_qtm src/protocol.cpp)
target_include_directories(hasel_drivers_qtm PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_drivers_qtm PUBLIC hasel::drivers Eigen3::Eigen PRIVATE hasel::warnings)
add_library(hasel::drivers_qtm ALIAS hasel_drivers_qtm)
