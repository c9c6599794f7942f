# shoulder-web: the operator console (docs/WEB.md). A gRPC client of shoulderd; it links the
# generated stubs and Boost.Beast, never the runtime.
add_library(hasel_web_gateway STATIC
  src/upstream.cpp src/hub.cpp src/tick_batch.cpp src/feed.cpp src/console_session.cpp src/metrics.cpp src/server.cpp)
target_include_directories(hasel_web_gateway PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
find_package(OpenSSL REQUIRED)
find_package(Threads REQUIRED)
target_link_libraries(hasel_web_gateway PUBLIC hasel::common hasel::proto gRPC::grpc++ Boost::boost OpenSSL::SSL nlohmann_json::nlohmann_json
  Threads::Threads PRIVATE hasel::warnings)
add_library(hasel::web_gateway ALIAS hasel_web_gateway)
# -O2: Beast's templates at -O3 took a minute to compile, for a gateway that spends its time in
# sendmsg (CI's 20-minute budget; docs/PERFORMANCE.md "The web console" was measured so).
if(CMAKE_BUILD_TYPE STREQUAL "Release")
  target_compile_options(hasel_web_gateway PRIVATE -O2)
endif()

add_executable(shoulder-web src/main.cpp)
target_compile_definitions(shoulder-web PRIVATE
  HASEL_WEB_ROOT="${CMAKE_CURRENT_SOURCE_DIR}/static"
  HASEL_WEB_VENDOR="${CMAKE_CURRENT_SOURCE_DIR}/node_modules/uplot/dist")
target_link_libraries(shoulder-web PRIVATE hasel::web_gateway hasel::warnings)
if(TARGET CLI11::CLI11)
  target_link_libraries(shoulder-web PRIVATE CLI11::CLI11)
endif()
