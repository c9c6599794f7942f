add_executable(hasel_bench core_bench.cpp)
target_link_libraries(hasel_bench PRIVATE benchmark::benchmark hasel::experiments hasel::warnings)

add_executable(hasel_rt_jitter realtime_jitter.cpp)
target_link_libraries(hasel_rt_jitter PRIVATE hasel::experiments hasel::warnings)

add_executable(hasel_fanout_bench fanout_bench.cpp)
target_compile_definitions(hasel_fanout_bench PRIVATE HASEL_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_link_libraries(hasel_fanout_bench PRIVATE hasel::service nlohmann_json::nlohmann_json hasel::warnings)
if(TARGET CLI11::CLI11)
  target_link_libraries(hasel_fanout_bench PRIVATE CLI11::CLI11)
endif()

add_executable(hasel_qtm_latency qtm_latency.cpp)
target_link_libraries(hasel_qtm_latency PRIVATE hasel::drivers_qtm hasel::drivers_sim hasel::warnings)
