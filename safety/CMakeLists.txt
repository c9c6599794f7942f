# Safety: the supervisor and the one output pipeline to the amplifiers.
add_library(hasel_safety src/output_stage.cpp src/supervisor.cpp)
target_include_directories(hasel_safety PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_safety PUBLIC hasel::drivers hasel::control PRIVATE hasel::warnings)
add_library(hasel::safety ALIAS hasel_safety)
