"""Sessions of trials run on the loop: posture trials (`trials`), learning sessions with their
file store (`session`), and the guard of a session's weights (`guard`)."""
