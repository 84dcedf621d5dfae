name: tiny_port
deploy: [[1, 1], [3, 1], [5, 1], [7, 1]]
