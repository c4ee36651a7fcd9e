"""The screens of the TUI. Each composes widgets and reads its data from the app's choices,
runner snapshot or the session store; none holds maths or protocol code."""
