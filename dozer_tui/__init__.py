"""The lab program: the `dozer-tui` command line, the services it composes, and the Textual app."""
