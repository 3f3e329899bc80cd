"""`rvt-ros bench ...`: each module measures one part (sim, render, control, model, train, record)
or the launched graph (decision), prints a table and writes JSON (rvt_ros.report). Benchmarks sit
above every library layer and may import any of them; nothing imports a benchmark."""
