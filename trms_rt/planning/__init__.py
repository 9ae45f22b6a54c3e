"""Between-trial planning on the model: the settle planner and the model trials it runs."""
