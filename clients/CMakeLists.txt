# Clients: shoulderctl (C++, CLI11) and the Python package (clients/python, not built: it uses the
# stubs generated into build/python).
add_subdirectory(cli)
