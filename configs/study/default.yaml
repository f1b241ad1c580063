num_walks: 50
seed: 0
chunk_size: 50
schemes: [uncalibrated, initial, online]
precision: float32
figures: true
