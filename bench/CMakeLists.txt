add_executable(hasel_bench core_bench.cpp)
target_link_libraries(hasel_bench PRIVATE benchmark::benchmark hasel::experiments hasel::warnings)

add_executable(hasel_rt_jitter realtime_jitter.cpp)
target_link_libraries(hasel_rt_jitter PRIVATE hasel::experiments hasel::warnings)
