"""The live operator view in the browser (``cobt serve web``).

A web process that joins the zenoh services like any other caller and serves pages: the skills and
composites of the planner's knowledge base; a skill's table, explanations, segmentation figure,
tree picture and BehaviorTree.CPP XML; the robots that are up; and a run page where an operator
starts or stops an execution and watches the tree's node statuses change live.

:mod:`cobt.web.app` holds the routes and the live streams, :mod:`cobt.web.pages` the HTML,
:mod:`cobt.web.server` the HTTP server; ``static/`` the page's one script and stylesheet.
"""
