# Issue 10: `nailforce view`, the technician's live page (docs/view.md). HTTP server:
# Debian's cpp-httplib; plots: Debian's libjs-chart.js, served from /usr/share/javascript.
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

# The page is embedded in the binary: page.html becomes a raw string literal.
set(NF_VIEW_PAGE ${CMAKE_CURRENT_SOURCE_DIR}/page.html)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${NF_VIEW_PAGE})
file(READ ${NF_VIEW_PAGE} NF_VIEW_PAGE_TEXT)
file(CONFIGURE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/view_page.cpp
     CONTENT "// Generated from daemon/view/page.html by daemon/view/CMakeLists.txt.\nnamespace nf::view {\nextern const char* const kPageHtml;\nconst char* const kPageHtml = R\"NFPAGE(@NF_VIEW_PAGE_TEXT@)NFPAGE\";\n}  // namespace nf::view\n"
     @ONLY)

add_library(nf_view view_server.cpp ${CMAKE_CURRENT_BINARY_DIR}/view_page.cpp)
target_include_directories(nf_view PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_view PUBLIC nlohmann_json::nlohmann_json nf_client Threads::Threads PRIVATE PkgConfig::HTTPLIB nf_warnings)

target_sources(nailforce PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/../cli/view_command.cpp)
target_link_libraries(nailforce PRIVATE nf_view)
