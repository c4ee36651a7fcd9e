"""Widgets render the state they are given; they hold no maths and no protocol code."""
