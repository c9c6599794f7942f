add_executable(hasel_bench core_bench.cpp)
target_link_libraries(hasel_bench PRIVATE benchmark::benchmark hasel::experiments hasel::warnings)
