# The experiment runner: the paper's protocol on the simulated rig.
add_library(hasel_experiments src/protocol.cpp src/sweep.cpp)
target_include_directories(hasel_experiments PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_experiments PUBLIC hasel::rig hasel::drivers_sim PRIVATE hasel::warnings)
add_library(hasel::experiments ALIAS hasel_experiments)

add_executable(shoulder-sim src/main.cpp src/sweep_cli.cpp)
target_compile_definitions(shoulder-sim PRIVATE HASEL_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_link_libraries(shoulder-sim PRIVATE hasel::experiments hasel::version nlohmann_json::nlohmann_json yaml-cpp hasel::warnings)
if(TARGET CLI11::CLI11)
  target_link_libraries(shoulder-sim PRIVATE CLI11::CLI11)
endif()
