"""The screens of the TUI. Each composes widgets and reads its data from the app's options,
runner snapshot or the session store; none holds maths or protocol code."""
