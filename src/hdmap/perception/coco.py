"""The MS COCO 2017 detection classes and what they are in our classes: shared by the
conversion script of the bundled real-image detector (scripts/convert_tfjs_detector.py,
which runs without hdmap's dependencies, so this module imports nothing) and the tests."""

# The 80 COCO names in the order of the detector's class index (@vladmandic/human's labels).
COCO = ["person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
        "traffic light", "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat",
        "dog", "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "backpack",
        "umbrella", "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball",
        "kite", "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket",
        "bottle", "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple",
        "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake",
        "chair", "couch", "potted plant", "bed", "dining table", "toilet", "tv", "laptop",
        "mouse", "remote", "keyboard", "cell phone", "microwave", "oven", "toaster", "sink",
        "refrigerator", "book", "clock", "vase", "scissors", "teddy bear", "hair drier",
        "toothbrush"]

# COCO name -> our class. Vehicles and people are dynamic obstacles (occluders, never map
# objects); stop sign, parking meter and bench have no class of ours yet and stay unmapped.
CLASS_MAP = {"traffic light": "traffic_light", "fire hydrant": "hydrant",
             "person": "dynamic_obstacle", "bicycle": "dynamic_obstacle",
             "car": "dynamic_obstacle", "motorcycle": "dynamic_obstacle",
             "bus": "dynamic_obstacle", "truck": "dynamic_obstacle"}
