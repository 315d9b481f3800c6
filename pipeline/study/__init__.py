"""Study: the study folder and everything that spans it — the layout of its paths, its summary,
validation of every file in it, and the whole-study workflow that runs every stage.

Consumes a study folder; produces the stages' outputs in it and reports on it. Only this
package (and the demo lab) sees every stage.
"""
