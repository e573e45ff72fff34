"""The operator console: a page served by the running rig (live camera views with the tracked
markers, beats, prompts, take controls) and a prompter page for the speaker.

:mod:`.feed` is the hand-over from the capture path (latest frame per camera, dropped, never
waited for), :mod:`.snapshot` the state the pages show, :mod:`.server` the web server (its own
thread and event loop) and :mod:`.binding` the address, token and URL rules.
"""
