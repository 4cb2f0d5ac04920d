"""The command line: each module parses its options, calls the library and prints. Nothing here
computes anything the library could not do by itself."""
