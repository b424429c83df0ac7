"""The procedural world's vocabulary of things: region types, object categories, attributes, words.

Owns what can exist in a house (Matterport region labels, object categories with the rooms they
belong in and their height in the view) and the synonyms the instruction writer draws from. The
feature renderer indexes the same lists, so the words and the pixels describe one world.
"""

from __future__ import annotations

from dataclasses import dataclass

# Matterport region labels (docs/r2r_formats.md, region labels) with names an instruction may use for them.
REGIONS: dict[str, tuple[str, ...]] = {
    "bathroom": ("bathroom", "washroom", "restroom", "full bathroom", "bath"),
    "bedroom": ("bedroom", "guest bedroom", "sleeping room", "master bedroom", "kids room", "nursery"),
    "closet": ("closet", "walk-in closet", "wardrobe room", "dressing room", "coat closet"),
    "dining room": ("dining room", "dining area", "breakfast room", "eating area", "dinette"),
    "entryway": ("entryway", "foyer", "entrance hall", "front entrance", "vestibule", "mudroom", "front hall"),
    "family room": ("family room", "den", "sitting room", "playroom", "living area"),
    "garage": ("garage", "car port", "workshop garage", "carport", "parking garage"),
    "hallway": ("hallway", "hall", "corridor", "passage", "landing", "gallery", "walkway"),
    "library": ("library", "study", "reading room", "book room", "archive"),
    "laundry room": ("laundry room", "laundry", "utility closet", "wash room", "laundry area"),
    "kitchen": ("kitchen", "kitchenette", "cooking area", "galley", "pantry"),
    "living room": ("living room", "lounge area", "great room", "salon", "main room"),
    "meeting room": ("meeting room", "conference room", "boardroom", "seminar room", "board room"),
    "lounge": ("lounge", "waiting lounge", "parlor", "sunroom", "drawing room"),
    "office": ("office", "home office", "workroom", "den office", "studio", "cubicle"),
    "porch": ("porch", "veranda", "front porch", "stoop", "screened porch"),
    "recreation room": ("recreation room", "game room", "rec room", "billiards room", "play area"),
    "stairs": ("stairs", "staircase", "stairway", "steps", "flight of stairs", "stair case"),
    "toilet": ("toilet", "powder room", "half bath", "water closet", "lavatory", "loo", "bathroom stall"),
    "utility room": ("utility room", "storage room", "boiler room", "mechanical room", "storeroom", "basement room"),
    "tv room": ("tv room", "media room", "television room", "theater room", "cinema room", "screening room"),
    "gym": ("gym", "exercise room", "fitness room", "workout room", "weight room", "training room"),
    "outdoor": ("patio", "yard", "garden", "terrace", "courtyard", "backyard", "lawn", "outside area"),
    "balcony": ("balcony", "deck", "sun deck", "loggia", "upper deck"),
    "bar": ("bar", "wet bar", "drinks area", "pub area", "cocktail lounge", "tavern"),
    "classroom": ("classroom", "school room", "lecture room", "study hall", "teaching room"),
    "spa": ("spa", "sauna", "hot tub room", "steam room", "wellness room", "massage room"),
}
REGION_TYPES: tuple[str, ...] = tuple(REGIONS)
OUTDOOR_REGIONS = frozenset({"porch", "outdoor", "balcony"})

# Weights for drawing a room's type (common rooms more often, like real houses).
REGION_WEIGHTS: dict[str, float] = {
    "bathroom": 3, "bedroom": 4, "closet": 1.5, "dining room": 2, "entryway": 1.5, "family room": 2,
    "garage": 1, "hallway": 4, "library": 1, "laundry room": 1.2, "kitchen": 2.5, "living room": 3,
    "meeting room": 0.6, "lounge": 1, "office": 1.5, "porch": 1, "recreation room": 0.8, "stairs": 0,
    "toilet": 1.2, "utility room": 0.8, "tv room": 1, "gym": 0.7, "outdoor": 1, "balcony": 0.8,
    "bar": 0.6, "classroom": 0.4, "spa": 0.5,
}

FLOOR_TYPES = ("carpet", "tile", "hardwood", "marble", "concrete", "grass", "stone")
REGION_FLOOR: dict[str, tuple[str, ...]] = {
    "bathroom": ("tile", "marble"), "toilet": ("tile",), "spa": ("tile", "stone"), "kitchen": ("tile", "hardwood"),
    "garage": ("concrete",), "utility room": ("concrete", "tile"), "laundry room": ("tile", "concrete"),
    "outdoor": ("grass", "stone"), "porch": ("stone", "hardwood"), "balcony": ("stone", "tile"),
    "gym": ("hardwood", "concrete"), "bedroom": ("carpet", "hardwood"), "closet": ("carpet",),
}
DEFAULT_FLOORS = ("hardwood", "carpet", "marble")

COLOURS = ("white", "black", "grey", "brown", "beige", "red", "blue", "green", "yellow", "orange",
           "purple", "pink", "silver", "gold", "cream", "navy", "teal", "tan", "maroon", "turquoise",
           "ivory", "charcoal", "olive", "lavender", "magenta", "mustard", "peach", "burgundy", "mint", "coral",
           "khaki", "scarlet", "crimson", "amber")
MATERIALS = ("wooden", "metal", "glass", "leather", "fabric", "marble", "plastic", "stone", "wicker",
             "ceramic", "velvet", "steel", "brass", "granite", "porcelain", "bamboo", "gold", "tile",
             "oak", "walnut", "pine", "mahogany", "chrome", "iron", "copper", "suede", "linen", "cotton", "rattan",
             "acrylic", "concrete", "cast-iron", "wool", "teak", "rubber", "aluminium")
SIZES = ("small", "large", "tall", "short", "tiny", "huge", "long", "wide")
STYLES = ("modern", "antique", "striped", "patterned", "round", "square", "rectangular", "oval",
          "shiny", "old", "new", "fancy", "plain", "rustic", "vintage", "colorful", "dark", "bright",
          "floral", "checkered", "polka-dot", "ornate", "sleek", "worn", "elegant", "cozy", "classic",
          "minimalist", "decorative", "industrial", "glossy", "matte", "carved", "folding", "cushioned", "lacquered")

# Height of an object in the panorama: 0 = low (seen in the -30 deg row), 1 = eye level, 2 = high.
LOW, MID, HIGH = 0, 1, 2


@dataclass(frozen=True)
class Category:
    name: str
    synonyms: tuple[str, ...]
    level: int
    materials: tuple[str, ...]
    rooms: tuple[str, ...]  # region types it is placed in ("*" = any indoor room)


def _c(name: str, syn: str, level: int, mats: str, rooms: str) -> Category:
    return Category(name, tuple([name] + [s for s in syn.split(",") if s]), level,
                    tuple(mats.split(",")), tuple(rooms.split(",")))


CATEGORIES: tuple[Category, ...] = (
    _c("bed", "double bed,single bed", MID, "wooden,metal,fabric", "bedroom"),
    _c("nightstand", "bedside table,night table", LOW, "wooden,glass,metal", "bedroom"),
    _c("dresser", "chest of drawers,bureau", MID, "wooden,metal", "bedroom,closet"),
    _c("wardrobe", "armoire,clothes cabinet", MID, "wooden,metal", "bedroom,closet"),
    _c("mirror", "wall mirror,looking glass", HIGH, "glass,brass,gold", "bathroom,bedroom,entryway,toilet,closet"),
    _c("sofa", "couch,settee", MID, "leather,fabric,velvet", "living room,family room,lounge,tv room"),
    _c("armchair", "easy chair,recliner", MID, "leather,fabric,velvet,wicker",
       "living room,family room,library,lounge"),
    _c("coffee table", "low table", LOW, "wooden,glass,marble", "living room,family room,lounge,tv room"),
    _c("television", "tv,flat screen", MID, "plastic,metal", "tv room,living room,family room,bedroom,recreation room"),
    _c("fireplace", "hearth,mantel", MID, "stone,marble,brass", "living room,family room,library,lounge"),
    _c("bookshelf", "bookcase,shelves of books", MID, "wooden,metal", "library,office,living room,classroom"),
    _c("desk", "writing desk,work desk", MID, "wooden,metal,glass", "office,library,bedroom,classroom"),
    _c("office chair", "swivel chair,desk chair", MID, "leather,plastic,fabric", "office,classroom,meeting room"),
    _c("computer", "monitor,laptop", MID, "plastic,metal", "office,classroom,meeting room"),
    _c("dining table", "long table,table", MID, "wooden,glass,marble", "dining room,kitchen"),
    _c("dining chair", "chair,high-backed chair", MID, "wooden,metal,leather", "dining room,kitchen,meeting room"),
    _c("chandelier", "hanging light,pendant lamp", HIGH, "glass,brass,gold", "dining room,entryway,living room,bar"),
    _c("refrigerator", "fridge,freezer", MID, "steel,metal", "kitchen,garage,bar"),
    _c("stove", "oven,cooktop,range", MID, "steel,metal", "kitchen"),
    _c("kitchen island", "island,breakfast counter", MID, "granite,marble,wooden", "kitchen"),
    _c("sink", "basin,wash basin", MID, "porcelain,steel,ceramic", "kitchen,bathroom,toilet,laundry room"),
    _c("microwave", "microwave oven", MID, "steel,plastic", "kitchen"),
    _c("bar stool", "stool,counter stool", MID, "metal,wooden,leather", "kitchen,bar"),
    _c("bathtub", "tub,bath", LOW, "porcelain,ceramic,marble", "bathroom,spa"),
    _c("shower", "shower stall,shower cabin", MID, "glass,tile,ceramic", "bathroom,spa,gym"),
    _c("toilet bowl", "commode,lavatory", LOW, "porcelain,ceramic", "bathroom,toilet"),
    _c("towel rack", "towel rail", MID, "metal,brass,bamboo", "bathroom,spa,toilet"),
    _c("washing machine", "washer,laundry machine", MID, "steel,plastic", "laundry room,utility room"),
    _c("dryer", "tumble dryer,clothes dryer", MID, "steel,plastic", "laundry room,utility room"),
    _c("ironing board", "ironing table", MID, "metal,fabric", "laundry room,closet"),
    _c("water heater", "boiler,furnace", MID, "metal,steel", "utility room,garage"),
    _c("car", "vehicle,sedan", MID, "metal,steel", "garage"),
    _c("workbench", "tool bench,work table", MID, "wooden,metal", "garage,utility room"),
    _c("bicycle", "bike", MID, "metal,steel", "garage,porch"),
    _c("treadmill", "running machine", MID, "metal,plastic", "gym"),
    _c("weight bench", "bench press,weight rack", LOW, "metal,leather", "gym"),
    _c("exercise bike", "stationary bike,spin bike", MID, "metal,plastic", "gym"),
    _c("pool table", "billiard table,snooker table", MID, "wooden,fabric", "recreation room,bar"),
    _c("ping pong table", "table tennis table", MID, "wooden,metal", "recreation room,garage"),
    _c("piano", "grand piano,upright piano", MID, "wooden", "living room,lounge,recreation room,library"),
    _c("bar counter", "counter,bar top", MID, "wooden,granite,marble", "bar"),
    _c("wine rack", "wine shelf,wine cabinet", MID, "wooden,metal", "bar,dining room,kitchen"),
    _c("whiteboard", "white board,marker board", HIGH, "plastic,metal", "classroom,meeting room,office"),
    _c("conference table", "meeting table,big table", MID, "wooden,glass", "meeting room"),
    _c("projector screen", "screen,projection screen", HIGH, "fabric,plastic", "meeting room,tv room,classroom"),
    _c("school desk", "student desk,small desk", MID, "wooden,metal,plastic", "classroom"),
    _c("hot tub", "jacuzzi,whirlpool", LOW, "stone,ceramic,plastic", "spa,outdoor,balcony"),
    _c("massage table", "massage bed", MID, "leather,wooden", "spa"),
    _c("patio table", "garden table,outdoor table", MID, "metal,wicker,stone", "outdoor,porch,balcony"),
    _c("lounge chair", "deck chair,sun lounger", LOW, "wicker,metal,plastic", "outdoor,porch,balcony,spa"),
    _c("grill", "barbecue,bbq", MID, "steel,metal", "outdoor,balcony,porch"),
    _c("railing", "banister,handrail", MID, "metal,wooden,glass", "balcony,stairs,porch"),
    _c("potted plant", "plant,houseplant,fern", LOW, "ceramic,plastic,stone", "*"),
    _c("painting", "picture,artwork,framed print", HIGH, "wooden,gold,metal", "*"),
    _c("floor lamp", "standing lamp,lamp", MID, "metal,brass,glass", "*"),
    _c("rug", "carpet,mat,area rug", LOW, "fabric,wicker,velvet", "*"),
    _c("clock", "wall clock,grandfather clock", HIGH, "wooden,brass,metal", "*"),
    _c("vase", "flower vase,urn", MID, "ceramic,glass,porcelain", "*"),
    _c("bench", "wooden bench,seat", LOW, "wooden,metal,stone", "entryway,hallway,porch,outdoor,gym"),
    _c("coat rack", "coat hanger,hat stand", MID, "wooden,metal", "entryway,hallway,closet"),
    _c("shoe cabinet", "shoe rack,shoe shelf", LOW, "wooden,metal", "entryway,closet"),
    _c("console table", "side table,hall table", MID, "wooden,glass,marble", "entryway,hallway,living room"),
    _c("ottoman", "footstool,pouf", LOW, "leather,fabric,velvet", "living room,bedroom,family room,lounge"),
    _c("cabinet", "cupboard,storage cabinet", MID, "wooden,metal,glass", "kitchen,dining room,office,utility room"),
    _c("filing cabinet", "file cabinet,drawers", MID, "metal,steel", "office,utility room"),
    _c("globe", "world globe", MID, "wooden,brass,plastic", "library,office,classroom"),
    _c("statue", "sculpture,bust", MID, "stone,marble,brass", "entryway,library,living room,outdoor"),
    _c("aquarium", "fish tank", MID, "glass", "living room,lounge,recreation room"),
    _c("crib", "baby bed,cot", MID, "wooden,metal", "bedroom"),
    _c("speaker", "loudspeaker,sound system", MID, "wooden,plastic", "tv room,recreation room,living room"),
    _c("arcade machine", "video game machine,pinball machine", MID, "plastic,metal", "recreation room"),
    _c("laundry basket", "hamper,clothes basket", LOW, "wicker,plastic,bamboo", "laundry room,bathroom,closet"),
    _c("shelving unit", "storage shelf,rack", MID, "metal,wooden", "utility room,garage,closet,laundry room"),
    _c("window", "large window,bay window", HIGH, "glass", "*"),
    _c("ceiling fan", "fan,overhead fan", HIGH, "wooden,metal,brass", "bedroom,living room,family room,porch,office"),
    _c("curtain", "curtains,drapes,blinds", HIGH, "fabric,linen,velvet,cotton",
       "bedroom,living room,dining room,tv room"),
    _c("radiator", "heater,heating unit", LOW, "metal,iron,cast-iron", "hallway,bathroom,bedroom,office,entryway"),
    _c("trash can", "garbage bin,wastebasket,bin", LOW, "plastic,steel,metal", "kitchen,office,garage,bathroom"),
    _c("umbrella stand", "umbrella holder", LOW, "ceramic,brass,metal", "entryway"),
    _c("table lamp", "desk lamp,reading lamp", MID, "ceramic,brass,glass", "bedroom,office,library,living room"),
    _c("bunk bed", "bunk beds,loft bed", MID, "wooden,metal,pine", "bedroom"),
    _c("toy chest", "toy box,toy bin", LOW, "wooden,plastic,pine", "bedroom,recreation room"),
    _c("rocking chair", "rocker,glider", MID, "wooden,wicker,oak", "porch,bedroom,library"),
    _c("hammock", "hanging bed", MID, "cotton,rattan,linen", "porch,outdoor,balcony"),
    _c("fountain", "water feature,birdbath", MID, "stone,concrete,marble", "outdoor"),
    _c("tree", "palm tree,small tree", HIGH, "wooden", "outdoor"),
    _c("flower bed", "flowers,garden bed,planter", LOW, "stone,wooden,concrete", "outdoor,porch,balcony"),
    _c("lawn mower", "mower", LOW, "metal,plastic", "garage,outdoor"),
    _c("tool chest", "toolbox,tool cabinet", MID, "metal,steel", "garage,utility room"),
    _c("ladder", "step ladder,stepladder", MID, "metal,wooden", "garage,utility room,closet"),
    _c("dishwasher", "dish washer", MID, "steel,chrome", "kitchen"),
    _c("coffee maker", "espresso machine,coffee machine", MID, "steel,chrome,plastic", "kitchen,bar,office"),
    _c("sideboard", "buffet,credenza,hutch", MID, "wooden,walnut,mahogany,oak", "dining room,living room"),
    _c("china cabinet", "display cabinet,curio cabinet", MID, "wooden,glass,mahogany", "dining room"),
    _c("jukebox", "record player,turntable", MID, "wooden,chrome,plastic", "bar,recreation room,lounge"),
    _c("dartboard", "dart board", HIGH, "fabric,wooden", "recreation room,bar,garage"),
    _c("foosball table", "soccer table", MID, "wooden,metal", "recreation room"),
    _c("punching bag", "boxing bag,heavy bag", MID, "leather,fabric", "gym"),
    _c("yoga mat", "exercise mat,gym mat", LOW, "plastic,fabric,rubber", "gym,spa"),
    _c("rowing machine", "rower", LOW, "metal,aluminium", "gym"),
    _c("lockers", "locker,storage lockers", MID, "metal,steel", "gym,classroom,garage"),
    _c("podium", "lectern,pulpit", MID, "wooden,oak", "classroom,meeting room"),
    _c("chalkboard", "blackboard,chalk board", HIGH, "stone,wooden", "classroom"),
    _c("easel", "art easel,drawing stand", MID, "wooden,pine", "classroom,office,library"),
    _c("sauna bench", "wooden bench,slatted bench", LOW, "wooden,teak,pine", "spa"),
    _c("vanity", "vanity table,dressing table,makeup table", MID, "wooden,marble,granite", "bathroom,bedroom"),
    _c("bar cart", "drinks trolley,serving cart", MID, "brass,gold,glass", "bar,dining room,lounge"),
    _c("stereo", "record cabinet,audio rack", MID, "wooden,plastic,walnut", "tv room,living room,lounge"),
    _c("bean bag", "beanbag chair,floor cushion", LOW, "fabric,suede,leather", "tv room,recreation room,bedroom"),
    _c("cat tree", "scratching post,pet bed", LOW, "fabric,wooden", "living room,family room"),
    _c("doormat", "welcome mat,entry mat", LOW, "fabric,rubber,wicker", "entryway,porch"),
)
CATEGORY_INDEX = {c.name: i for i, c in enumerate(CATEGORIES)}
INDOOR_ANY = [c for c in CATEGORIES if "*" in c.rooms]


def categories_for(region: str) -> list[Category]:
    specific = [c for c in CATEGORIES if region in c.rooms]
    if region in OUTDOOR_REGIONS:
        return specific + [c for c in INDOOR_ANY if c.name in ("potted plant", "statue")]
    return specific + INDOOR_ANY


def name_kinds() -> dict[str, frozenset[tuple[str, str]]]:
    """Every name an instruction may use for a room or an object -> what it names: ("room", region
    type) and / or ("object", category); a few names are both ("bath": a bathroom and a bathtub)."""
    kinds: dict[str, set[tuple[str, str]]] = {}
    for region, names in REGIONS.items():
        for n in names:
            kinds.setdefault(n, set()).add(("room", region))
    for c in CATEGORIES:
        for n in c.synonyms:
            kinds.setdefault(n, set()).add(("object", c.name))
    return {n: frozenset(k) for n, k in kinds.items()}


# ----------------------------------------------------------------- instruction words
WALK = ("walk", "go", "head", "move", "proceed", "continue", "make your way", "travel", "step")
ENTER = ("enter", "go into", "walk into", "step into", "head into", "come into", "move into")
EXIT = ("exit", "leave", "walk out of", "go out of", "step out of", "get out of")
THROUGH = ("through", "across", "past")
STOP_SENTENCE = "that is your destination"  # a stop phrase that is a clause of its own, not a verb
STOP_VERBS = ("stop", "wait", "halt", "stand", "pause", "come to a stop", "remain", "stay", "finish", "end up",
        "you are done", "stand still", STOP_SENTENCE)
STOP_NEAR = ("next to", "beside", "near", "in front of", "by", "close to", "right by", "just past")
TURN_WORD = ("turn", "make a", "take a", "bear", "veer", "swing")
STRAIGHT = ("straight", "forward", "straight ahead", "ahead")
AROUND = ("turn around", "turn back", "do a u-turn", "face the other way", "spin around")
PASS = ("pass", "walk past", "go past", "move past", "walk by", "go by", "pass by")
STAIRS_WORDS = ("stairs", "staircase", "stairway", "steps")  # what instructions call a flight of stairs
UP = ("go up", "walk up", "climb", "head up", "take")
DOWN = ("go down", "walk down", "descend", "head down", "take")
THEN = ("then", "and then", "next", "after that", "afterwards", "now", "once there")
UNTIL = ("until you reach", "until you get to", "till you come to", "until you arrive at")
ORDINAL = ("first", "second", "third", "fourth")
OPENING = ("you are in", "you are standing in", "starting in", "you start in", "beginning in", "from", "while in",
           "standing inside")
DISTANCE = ("about {n} meters", "roughly {n} metres", "around {n} steps", "approximately {n} meters",
            "a few steps", "several steps", "a couple of steps", "just a bit", "a short distance")
COUNT = ("one", "two", "three", "four", "five", "six", "seven")
DOOR = ("door", "doorway", "open door", "entrance", "archway")
ADVERB = ("slightly", "quickly", "carefully", "slowly", "immediately")
SIDE = {side: (f"on your {side}", f"to your {side}", f"on the {side} side", f"on the {side}-hand side",
               f"off to the {side}") for side in ("left", "right")}
FLOOR_ADJ = {"carpet": ("carpeted", "carpet-covered"), "tile": ("tiled", "tile-floored"),
             "hardwood": ("wood-floored", "hardwood"), "marble": ("marble-floored", "polished"),
             "concrete": ("bare", "unfinished"), "grass": ("grassy", "green"), "stone": ("paved", "stone-floored")}
ROOM_SIZE_ADJ = {"small": ("small", "little", "tiny", "cramped", "narrow"),
                 "large": ("large", "big", "spacious", "huge", "wide", "open")}
KEEP_GOING = ("keep going", "keep walking", "carry on", "continue on", "keep moving", "press on")
SEE = ("you will see", "you should see", "look for", "there is", "watch for", "notice", "spot")
AT_END = ("at the end of", "at the far end of", "in the corner of", "along the wall of", "near the middle of",
          "on the other side of", "across")
