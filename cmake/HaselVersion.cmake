# The software version, from git tags (docs/DEPLOY.md, "Versions and releases"). Sets HASEL_VERSION:
#   - `git describe --tags --always --dirty --match v[0-9]*` without the tag's 'v': on the tag
#     v0.15.0 it is 0.15.0; three commits later 0.15.0-3-g1a2b3c4; with uncommitted changes
#     0.15.0-3-g1a2b3c4-dirty;
#   - no tag reachable: PROJECT_VERSION and the commit, 0.15.0-g1a2b3c4;
#   - no git or no repository (a tarball, an export): PROJECT_VERSION, project() in CMakeLists.txt.
# It is computed when cmake configures, and cmake re-runs when HEAD moves, a branch or tag changes
# (those .git files are configure dependencies): a commit or a new tag never leaves a stale
# version behind. Edits after configuring show as -dirty only from the next configure; the index
# is not a dependency, since `git status` rewrites it and every status would re-run cmake.
# The generated header is included by one source file (version/src/version.cpp), so a new version
# recompiles that file and relinks only the programs that print it.

set(HASEL_VERSION "${PROJECT_VERSION}")
set(HASEL_VERSION_SOURCE "CMakeLists.txt (no git repository)")
find_package(Git QUIET)
if(GIT_EXECUTABLE)
  execute_process(COMMAND "${GIT_EXECUTABLE}" rev-parse --show-toplevel --absolute-git-dir --git-common-dir
    WORKING_DIRECTORY "${PROJECT_SOURCE_DIR}" RESULT_VARIABLE _hasel_rc OUTPUT_VARIABLE _hasel_dirs
    ERROR_QUIET OUTPUT_STRIP_TRAILING_WHITESPACE)
  if(_hasel_rc EQUAL 0)
    string(REPLACE "\n" ";" _hasel_dirs "${_hasel_dirs}")
    list(GET _hasel_dirs 0 _hasel_top)
    list(GET _hasel_dirs 1 _hasel_git_dir)
    list(GET _hasel_dirs 2 _hasel_common_dir)
    # A source tree unpacked inside another repository is not that repository's commit.
    file(REAL_PATH "${_hasel_top}" _hasel_top)
    file(REAL_PATH "${PROJECT_SOURCE_DIR}" _hasel_src)
    if(NOT _hasel_top STREQUAL _hasel_src)
      set(_hasel_rc 1)
    endif()
  endif()
  if(_hasel_rc EQUAL 0)
    get_filename_component(_hasel_common_dir "${_hasel_common_dir}" ABSOLUTE BASE_DIR "${PROJECT_SOURCE_DIR}")
    # What moves the version: HEAD, the branch it points at, packed refs, the tags.
    set(_hasel_deps "${_hasel_git_dir}/HEAD" "${_hasel_common_dir}/packed-refs" "${_hasel_common_dir}/refs/tags")
    execute_process(COMMAND "${GIT_EXECUTABLE}" symbolic-ref -q HEAD WORKING_DIRECTORY "${PROJECT_SOURCE_DIR}"
      OUTPUT_VARIABLE _hasel_branch ERROR_QUIET OUTPUT_STRIP_TRAILING_WHITESPACE)
    if(_hasel_branch)
      list(APPEND _hasel_deps "${_hasel_common_dir}/${_hasel_branch}")
    endif()
    foreach(_f IN LISTS _hasel_deps)
      if(EXISTS "${_f}")  # a missing one (no packed-refs yet) would be a dependency never satisfied
        set_property(DIRECTORY "${PROJECT_SOURCE_DIR}" APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${_f}")
      endif()
    endforeach()
    execute_process(COMMAND "${GIT_EXECUTABLE}" describe --tags --always --dirty --match "v[0-9]*"
      WORKING_DIRECTORY "${PROJECT_SOURCE_DIR}" RESULT_VARIABLE _hasel_rc OUTPUT_VARIABLE _hasel_describe
      ERROR_QUIET OUTPUT_STRIP_TRAILING_WHITESPACE)
    if(_hasel_rc EQUAL 0 AND _hasel_describe MATCHES "^v([0-9].*)$")
      set(HASEL_VERSION "${CMAKE_MATCH_1}")
      set(HASEL_VERSION_SOURCE "git describe")
      # A tag and project(VERSION) that disagree: the release was tagged without bumping CMakeLists.txt.
      if(NOT HASEL_VERSION MATCHES "^${PROJECT_VERSION}([-+].*)?$")
        message(WARNING "version: the tag says ${HASEL_VERSION}, project(VERSION) says ${PROJECT_VERSION}; "
          "bump project(VERSION) in CMakeLists.txt at each release (docs/DEPLOY.md)")
      endif()
    elseif(_hasel_rc EQUAL 0 AND _hasel_describe)
      set(HASEL_VERSION "${PROJECT_VERSION}-g${_hasel_describe}")  # --always: the commit, no tag
      set(HASEL_VERSION_SOURCE "CMakeLists.txt and the commit (no v* tag reachable)")
    endif()
  endif()
endif()
message(STATUS "hasel-shoulder version ${HASEL_VERSION} (from ${HASEL_VERSION_SOURCE})")
