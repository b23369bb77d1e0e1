stereo: {disparity: {min_disparity: 128, num_disparities: 112}}
